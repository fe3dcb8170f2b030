"""Diffusion chunk policy: DDPM training with epsilon prediction, DDIM (eta = 0) sampling.

Same backbone as the flow policy (``DenoiserBackbone``); the time it sees is k / T.
Noise schedule: squared cosine (``squaredcos_cap_v2`` of diffusers / diffusion_policy).
DDIM timesteps use diffusers' default "leading" spacing (k = (n-1) T/n, ..., T/n, 0, then
abar = 1). Starting at k = T - 1 ("trailing") would divide the noise estimate's error by
sqrt(abar_{T-1}) ~ 4e-4 in the first update; "leading" keeps it at 1/sqrt(abar) ~ 6.
There is no x0 clipping: actions are standardized, not scaled to [-1, 1].
"""

from __future__ import annotations

import math

import torch

from remac_ft.policies.base import ShapeMeta, TrainTerms
from remac_ft.policies.denoiser import DenoiserPolicy, randn
from remac_ft.policies.diffusion.config import DiffusionConfig


def squaredcos_alphas_cumprod(num_timesteps: int, max_beta: float = 0.999) -> torch.Tensor:
    """abar_k for k = 0..T-1 from the cosine schedule (Nichol & Dhariwal 2021), betas capped."""
    def f(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = torch.tensor([min(1 - f((i + 1) / num_timesteps) / f(i / num_timesteps), max_beta)
                          for i in range(num_timesteps)], dtype=torch.float64)
    return torch.cumprod(1 - betas, 0).float()


class DiffusionPolicy(DenoiserPolicy):
    policy_type = "diffusion"
    config_class = DiffusionConfig
    clean_time = 0.0  # k = 0: the least noisy training step

    def __init__(self, config: DiffusionConfig, shape_meta: ShapeMeta):
        super().__init__(config, shape_meta)
        # derived from the config, so not saved in checkpoints
        self.register_buffer("alphas_cumprod", squaredcos_alphas_cumprod(config.num_train_timesteps), persistent=False)

    @property
    def num_train_timesteps(self) -> int:
        return int(self.config.num_train_timesteps)

    def training_terms(self, obs, actions, *, clean=None, delay=None, prefix_input="clean", noise=None) -> TrainTerms:
        """pred = eps_hat(x_k, o, k), target = eps; noise = {"eps": (B,P,D), "k": (B,) long}."""
        self._check_actions(actions)
        clean = actions if clean is None else clean
        if noise is None:
            noise = {"eps": torch.randn_like(actions),
                     "k": torch.randint(0, self.num_train_timesteps, (actions.shape[0],), device=actions.device)}
        eps, k = noise["eps"], noise["k"]
        ab = self.alphas_cumprod[k][:, None, None]
        x = ab.sqrt() * clean + (1 - ab).sqrt() * eps
        x = self._prefix_input(x, clean, delay, prefix_input)
        t = k.float() / self.num_train_timesteps
        tokens = self.net.obs_encoder(obs)
        ft = self._clean_time(self._training_clean_rows(delay, prefix_input, x), tokens)
        pred = self.net(x, tokens, t, self._token_mask(delay, self.chunk_size, x), fixed=ft)
        return TrainTerms(pred, eps, "l2", None, {"eps": eps, "k": k}, {})

    def _timesteps(self, n: int) -> list[int]:
        if n > self.num_train_timesteps:
            raise ValueError(f"num_steps {n} exceeds num_train_timesteps {self.num_train_timesteps}")
        ratio = self.num_train_timesteps // n
        return [i * ratio for i in reversed(range(n))]

    def predict_chunk(self, obs, prefix=None, delay=0, *, method="hold", num_steps=None, init="prefix",
                      rtc_weights=None, rtc_beta=5.0, generator=None) -> torch.Tensor:
        """DDIM (eta = 0) from Gaussian noise, one batched network call per step.

        "hold": x[:, :d] = prefix[:, :d] before every step and at the end (the clean prefix,
        as in training with prefix_input="clean"); always starts from noise, ``init`` is
        accepted for interface compatibility and ignored. With ``config.prefix_time="clean"``
        the held rows carry the clean time k = 0 (per-token time), the others k / T.
        "rtc": DDIM with eta = 0 *is* an Euler step of the rectified flow in the coordinates
        x_f = s x, s = 1 / (sqrt(abar) + sqrt(1 - abar)), at flow time
        tau = s sqrt(abar), with velocity v = x0_hat - eps_hat. So we apply RTC's guidance
        exactly as in the flow policy, in those coordinates: x1_hat = x0_hat =
        (x - sqrt(1 - abar) eps_hat) / sqrt(abar), g = J^T (W * (A_p - x0_hat)) with J taken
        w.r.t. x_f (the VJP w.r.t. x divided by s), x_f <- x_f + (tau' - tau)(v + c(tau) g),
        then back to x = x_f / s'. With beta = 0 this reduces to plain DDIM.
        """
        b, n, use_prefix, mask = self._sampling_args(obs, prefix, delay, method, num_steps, init)
        tokens = self.net.obs_encoder(obs)
        x = randn((b, self.chunk_size, self.action_dim), generator, self.device)
        tm = None if mask is None else mask[..., 0].float()
        held = None if mask is None else ~mask[..., 0]  # rows < d: held at the clean prefix
        rtc = use_prefix and method == "rtc"
        if rtc:
            w = self._rtc_weights(rtc_weights, prefix)
            tokens = tokens.detach()
        ks = self._timesteps(n)
        # the held rows at the clean time: every step's modulation made once per chunk
        ft = None if rtc else self._clean_time(held, tokens, [k / self.num_train_timesteps for k in ks])
        abar = self.alphas_cumprod.double().tolist()
        for i, k in enumerate(ks):
            ab = abar[k]
            ab_prev = abar[ks[i + 1]] if i + 1 < n else 1.0
            t = torch.full((b,), k / self.num_train_timesteps, device=self.device)
            if mask is not None:
                x = torch.where(mask, x, prefix)
            if rtc:
                s, s_prev = 1 / (math.sqrt(ab) + math.sqrt(1 - ab)), 1 / (math.sqrt(ab_prev) + math.sqrt(1 - ab_prev))
                tau, tau_prev = s * math.sqrt(ab), s_prev * math.sqrt(ab_prev)
                with torch.enable_grad():
                    xg = x.detach().requires_grad_(True)
                    eps_hat = self.net(xg, tokens, t)
                    x0_hat = (xg - math.sqrt(1 - ab) * eps_hat) / math.sqrt(ab)
                    (g,) = torch.autograd.grad(x0_hat, xg, w * (prefix - x0_hat.detach()))
                v = (x0_hat - eps_hat).detach()
                x_f = s * xg.detach() + (tau_prev - tau) * (v + self._rtc_guidance_weight(tau, rtc_beta) * g / s)
                x = x_f / s_prev
            else:
                eps_hat = self.net(x, tokens, t, tm, fixed=None if ft is None else ft[i])
                x0_hat = (x - math.sqrt(1 - ab) * eps_hat) / math.sqrt(ab)
                x = math.sqrt(ab_prev) * x0_hat + math.sqrt(1 - ab_prev) * eps_hat
        if mask is not None:
            x = torch.where(mask, x, prefix)
        return x
