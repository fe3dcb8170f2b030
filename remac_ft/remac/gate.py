"""The delay-gated adapter of the authors' released REMAC code (SPEC section 11).

Every gated LoRA layer computes, per action row i with mask m_i = 1[i >= d],

    y = W x + m_i * s * B(dropout(A(x + mask_proj(m_i))))

so on the prefix rows (i < d) the adapter is off and their features are the base's, and
every adapted layer is told d through a trained ``Linear(1, in_features)`` (``mask_proj``).
Layers that do not work per action row (the observation encoder, ACT's memory) keep a plain
LoRA; a policy says which layers are per row with ``ChunkPolicy.gate_layout()``:

* ``"rows"``: the layer's input is (B, P, F), one token per action row;
* ``"tail"``: the input is (B, N + P, F) with the P action rows last (the denoiser's
  [observation tokens; action tokens] sequence): the N leading tokens carry m = 1.

The gate is built on peft's own LoRA layers with forward hooks on their ``lora_A`` /
``lora_B`` (peft's input dropout is set to 0; the released code's dropout after A runs in
the hook), so ``disable_adapter()`` still gives the exact frozen base. The row mask of a
call comes from the policy contract's arguments (``predict_chunk``'s ``delay`` when the
prefix is held, ``training_terms``' ``delay``); no prefix means m = 1 in every row, the same
as d = 0.

A gated adapter cannot be folded into plain weights without changing the prefix rows. Two
exports: the gated model kept at inference (``load_remac`` rebuilds it; evaluation and
``serve`` run it folded per row, ``remac/fused.py``: the same chunks at half the hooked cost), and
``merge_ungated``: the adapter with m = 1 everywhere folded in (W + s B A, bias + s B A
mask_proj(1)), exact at d = 0 and the "no extra cost" checkpoint the paper implies.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import torch
from peft.tuners.lora import LoraLayer
from safetensors.torch import load_file, save_file
from torch import nn

from remac_ft.policies.base import delay_mask

GATE_FILE = "gate.safetensors"
LAYOUTS = ("rows", "tail")
ADAPTER = "default"


def _key(name: str) -> str:
    return name.replace(".", "__")


class RowMask:
    """The row mask of the current call, shared by every gated layer of one policy (the hooks
    of ``RowGate`` and the layers of ``fused.fuse_gated``): m per token of a layer's input.
    The tokens of a call are built once per layout and length, not once per layer."""

    def __init__(self, chunk_size: int):
        self.chunk_size = int(chunk_size)
        self.mask: torch.Tensor | None = None  # (B, P) of the current call; None = every row on
        self._cache: dict = {}

    def tokens(self, x: torch.Tensor, kind: str) -> torch.Tensor:
        """(B, T, 1): m for each token of ``x`` (B, T, F)."""
        if x.dim() != 3:
            raise ValueError(f"a gated layer needs (B, T, F) inputs, got {tuple(x.shape)}")
        b, t = x.shape[:2]
        key = (kind, b, t, x.dtype, x.device)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        p = self.chunk_size
        m = torch.ones(b, p, device=x.device, dtype=x.dtype) if self.mask is None else self.mask.to(x.device, x.dtype)
        if m.shape[0] != b:
            m = m.expand(b, -1) if m.shape[0] == 1 else None
            if m is None:
                raise ValueError(f"row mask batch {self.mask.shape[0]} does not match the input's {b}")
        if kind == "rows":
            if t != p:
                raise ValueError(f"layout 'rows' needs {p} tokens, the input has {t}")
            out = m[..., None]
        else:
            if t < p:
                raise ValueError(f"layout 'tail' needs at least {p} tokens, the input has {t}")
            out = torch.cat([torch.ones(b, t - p, device=x.device, dtype=x.dtype), m], 1)[..., None]
        self._cache[key] = out
        return out

    def on(self, x: torch.Tensor, kind: str) -> torch.Tensor:
        """(B, T, 1) bool: the tokens of ``x`` whose adapter is on (m = 1)."""
        key = ("on", kind, *x.shape[:2], x.device)
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = self.tokens(x, kind) > 0.5
        return hit

    def held_span(self, x: torch.Tensor, kind: str) -> tuple[int, int] | None:
        """The tokens of ``x`` whose adapter is off as one range ``(a, b)`` when every batch
        row holds the same leading rows (``delay_mask`` of one delay; ``(a, a)``: none held),
        else None (rows held differently across the batch: use ``on``)."""
        key = ("span", kind, x.shape[1])
        if key in self._cache:
            return self._cache[key]
        span = None
        if self.mask is not None:
            self.tokens(x, kind)  # the layout's token count checked, as the hooks do
            on = self.mask > 0.5
            d = int((~on[0]).sum())
            if bool((on == (torch.arange(on.shape[-1], device=on.device) >= d)).all()):
                a = 0 if kind == "rows" else int(x.shape[1]) - self.chunk_size
                span = (a, a + d)
        self._cache[key] = span
        return span

    @contextlib.contextmanager
    def rows(self, mask: torch.Tensor | None):
        prev, prev_cache = self.mask, self._cache
        self.mask, self._cache = mask, {}
        try:
            yield
        finally:
            self.mask, self._cache = prev, prev_cache


def route_delay(policy, holder: RowMask) -> None:
    """Route the policy contract's delay into ``holder``: ``predict_chunk`` (when the prefix
    is held) and ``training_terms`` set the row mask of their call."""
    predict, terms = policy.predict_chunk, policy.training_terms
    p = int(policy.chunk_size)

    def predict_chunk(obs, prefix=None, delay=0, *, method="hold", **kw):
        held = prefix is not None and method == "hold"
        b = obs["state"].shape[0]
        mask = delay_mask(delay if torch.is_tensor(delay) else int(delay), p, b,
                          device=obs["state"].device) if held else None
        with holder.rows(mask):
            return predict(obs, prefix, delay, method=method, **kw)

    def training_terms(obs, actions, **kw):
        d = kw.get("delay")
        with holder.rows(None if d is None else delay_mask(d.to(actions.device), p)):
            return terms(obs, actions, **kw)

    # plain instance attributes (not submodules)
    policy.__dict__.update(predict_chunk=predict_chunk, training_terms=training_terms)


class RowGate(nn.Module):
    """mask_proj per gated layer and the hooks that apply the gate (and the dropout after A)."""

    def __init__(self, policy: nn.Module, mask_proj: bool = True, dropout: float = 0.0):
        super().__init__()
        layout = policy.gate_layout()
        bad = {k: v for k, v in layout.items() if v not in LAYOUTS}
        if bad:
            raise ValueError(f"gate_layout() values must be one of {LAYOUTS}, got {bad}")
        lora = {n: m for n, m in policy.named_modules() if isinstance(m, LoraLayer) and ADAPTER in m.lora_A}
        self.layout = {n: layout[n] for n in lora if n in layout}
        if not self.layout:
            raise ValueError(
                f"remac.adapter_gate=mask: none of the LoRA layers ({sorted(lora)[:4]}...) is a per-row layer of "
                f"{type(policy).__name__}.gate_layout(); target the action-row layers (remac.target_modules)")
        self.chunk_size = int(policy.chunk_size)
        self.row_mask = RowMask(self.chunk_size)
        self.dropout = float(dropout)
        self.proj = nn.ModuleDict()
        if mask_proj:
            for n in self.layout:
                lin = nn.Linear(1, lora[n].in_features)
                self.proj[_key(n)] = lin.to(lora[n].lora_A[ADAPTER].weight.device)
        self._handles = []
        for n, kind in self.layout.items():
            layer = lora[n]
            if float(getattr(layer.lora_dropout[ADAPTER], "p", 0.0)) > 0:
                raise ValueError(f"{n}: the gated adapter applies dropout after A itself; build the peft "
                                 f"adapter with lora_dropout=0 (wrap_lora does)")
            self._handles += [
                layer.lora_A[ADAPTER].register_forward_pre_hook(self._pre_a(n, kind)),
                # dropout after A, in the train/eval mode of the layer it sits in (the gate
                # itself is not inside the policy's module tree)
                layer.lora_A[ADAPTER].register_forward_hook(
                    lambda m, i, out: nn.functional.dropout(out, self.dropout, training=m.training)),
                layer.lora_B[ADAPTER].register_forward_hook(self._post_b(kind)),
            ]

    def _pre_a(self, name: str, kind: str):
        key = _key(name)

        def hook(module, args):
            if key not in self.proj:
                return None
            (x,) = args
            return (x + self.proj[key](self.row_mask.tokens(x, kind)),)
        return hook

    def _post_b(self, kind: str):
        def hook(module, args, out):
            return out * self.row_mask.tokens(out, kind)
        return hook

    def rows(self, mask: torch.Tensor | None):
        return self.row_mask.rows(mask)

    def remove(self) -> None:
        for h in self._handles:
            h.remove()
        self._handles = []

    # --- persistence ---------------------------------------------------------------------
    def save(self, directory: Path) -> None:
        save_file({k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()},
                  str(Path(directory) / GATE_FILE))

    def load(self, directory: Path) -> None:
        f = Path(directory) / GATE_FILE
        if not f.exists():
            raise FileNotFoundError(f"{directory}: the gated adapter's {GATE_FILE} is missing")
        state = load_file(str(f))
        missing, unexpected = self.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise ValueError(f"{f}: gate weights do not fit this policy (missing {missing[:3]}, "
                             f"unexpected {unexpected[:3]})")


def attach_gate(policy, mask_proj: bool = True, dropout: float = 0.0) -> RowGate:
    """Gate ``policy``'s LoRA layers and route the contract's delay into the gate: the
    policy's ``predict_chunk`` / ``training_terms`` set the row mask of their call."""
    gate = RowGate(policy, mask_proj, dropout)
    route_delay(policy, gate.row_mask)
    policy.__dict__["row_gate"] = gate  # not a submodule: the gate's weights are saved on their own
    return gate


@torch.no_grad()
def merge_ungated(peft_model, gate: RowGate):
    """Fold the adapter with m = 1 in every row into plain weights (W + s B A; the bias
    gains s B A mask_proj(1)); a plain policy of the original class."""
    policy = peft_model.base_model.model
    lora = {n: m for n, m in policy.named_modules() if isinstance(m, LoraLayer) and ADAPTER in m.lora_A}
    corrections = {}
    for n in gate.layout:
        proj = gate.proj[_key(n)] if _key(n) in gate.proj else None
        if proj is None:
            continue
        layer = lora[n]
        a, b = layer.lora_A[ADAPTER].weight, layer.lora_B[ADAPTER].weight
        corrections[n] = layer.scaling[ADAPTER] * (b @ (a @ (proj.weight[:, 0] + proj.bias)))
    gate.remove()
    merged = peft_model.merge_and_unload()
    mods = dict(merged.named_modules())
    for n, c in corrections.items():
        lin = mods[n]
        if lin.bias is None:
            lin.bias = nn.Parameter(torch.zeros(lin.out_features, device=c.device, dtype=c.dtype))
        lin.bias.add_(c.to(lin.bias.dtype))
    for attr in ("predict_chunk", "training_terms", "row_gate"):
        merged.__dict__.pop(attr, None)
    return merged
