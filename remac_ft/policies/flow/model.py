"""Flow-matching chunk policy (rectified flow, RTC/pi0 convention: tau = 0 noise, 1 data).

Training: x_tau = (1 - tau) eps + tau A, target u = A - eps, tau ~ U(0, 1).
Sampling: Euler integration of dx/dtau = v(x, o, tau) from noise with n steps (eq. 1),
optionally holding a known prefix (eq. 7) or guiding toward it (RTC).
"""

from __future__ import annotations

import torch

from remac_ft.policies.base import TrainTerms
from remac_ft.policies.denoiser import DenoiserPolicy, randn
from remac_ft.policies.flow.config import FlowConfig


class FlowPolicy(DenoiserPolicy):
    policy_type = "flow"
    config_class = FlowConfig

    def training_terms(self, obs, actions, *, clean=None, delay=None, prefix_input="clean", noise=None) -> TrainTerms:
        """pred = v(x_tau, o, tau), target = actions - eps; noise = {"eps": (B,P,D), "t": (B,)}."""
        self._check_actions(actions)
        clean = actions if clean is None else clean
        if noise is None:
            noise = {"eps": torch.randn_like(actions), "t": torch.rand(actions.shape[0], device=actions.device)}
        eps, t = noise["eps"], noise["t"]
        x = (1 - t[:, None, None]) * eps + t[:, None, None] * clean
        x = self._prefix_input(x, clean, delay, prefix_input)
        tokens = self.net.obs_encoder(obs)
        ft = self._clean_time(self._training_clean_rows(delay, prefix_input, x), tokens)
        pred = self.net(x, tokens, t, self._token_mask(delay, self.chunk_size, x), fixed=ft)
        return TrainTerms(pred, actions - eps, "l2", None, {"eps": eps, "t": t}, {})

    def predict_chunk(self, obs, prefix=None, delay=0, *, method="hold", num_steps=None, init="prefix",
                      rtc_weights=None, rtc_beta=5.0, generator=None) -> torch.Tensor:
        """Euler integration with n steps, one batched network call per step.

        "hold": A <- m * (A + v / n) + (1 - m) * A_p (written with ``torch.where`` so the
        held rows equal the prefix bit for bit); A^0 = A_p (``init="prefix"``) or noise with
        the held rows set to the prefix (``init="noise"``). With ``config.prefix_time="clean"``
        the held rows carry tau = 1 (per-token time), the others the step's tau.
        "rtc": start from noise; each step v_guided = v + c * J^T (W * (A_p - x1_hat)) with
        x1_hat = x + (1 - tau) v, J = d x1_hat / d x (one vector-Jacobian product),
        c = min(beta, (1 - tau) / (tau r_tau^2)). ``delay`` is not used: ``rtc_weights``
        already encode it.
        """
        b, n, use_prefix, mask = self._sampling_args(obs, prefix, delay, method, num_steps, init)
        tokens = self.net.obs_encoder(obs)
        x = randn((b, self.chunk_size, self.action_dim), generator, self.device)
        if mask is not None:
            x = prefix.clone() if init == "prefix" else torch.where(mask, x, prefix)
        tm = None if mask is None else mask[..., 0].float()
        held = None if mask is None else ~mask[..., 0]  # rows < d: held at the clean prefix
        rtc = use_prefix and method == "rtc"
        # the held rows at the clean time: every step's modulation made once per chunk
        ft = None if rtc else self._clean_time(held, tokens, [i / n for i in range(n)])
        if rtc:
            w = self._rtc_weights(rtc_weights, prefix)
            tokens = tokens.detach()
        for i in range(n):
            tau = i / n
            t = torch.full((b,), tau, device=self.device)
            if rtc:
                with torch.enable_grad():
                    xg = x.detach().requires_grad_(True)
                    v = self.net(xg, tokens, t)
                    x1_hat = xg + (1 - tau) * v
                    (g,) = torch.autograd.grad(x1_hat, xg, w * (prefix - x1_hat.detach()))
                x = (xg + (v + self._rtc_guidance_weight(tau, rtc_beta) * g) / n).detach()
            else:
                x = x + self.net(x, tokens, t, tm, fixed=None if ft is None else ft[i]) / n
                if mask is not None:
                    x = torch.where(mask, x, prefix)
        return x
