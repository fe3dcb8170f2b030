"""The delay-gated adapter folded for inference: the same outputs at half the hooked cost.

Evaluated through peft's layers and the gate's hooks (``gate.RowGate``), the released REMAC's
adapter costs ~3x the base at batch 1 on CPU (benchmarks/gate_latency.py): every gated layer
runs the base matmul, A, B, the mask projection and two hooks. On a robot that time is delay
(the official finetune starved at 40 ms injected on the delay-sensitive variant where `best`,
at the base's cost, did not; docs/results/realtime.md).

Per row the gated layer is one of two affine maps (gate.py's formula with m in {0, 1}):

    m = 0 (a held prefix row):  y = W x + b
    m = 1:                      y = (W + s B A) x + b + s B A mask_proj(1)

so ``fuse_gated`` folds each gated layer into a ``RowGatedLinear`` holding both: the adapted
map on every token, then the base's on the held block only when the batch shares one delay
(``RowMask.held_span``: the d held rows are one run of tokens; one matmul when no row is
held), else both maps chosen per token by the row mask (per-sample delays),
merges the ungated LoRA layers into plain weights, and drops peft and the hooks. Dropout
is off at inference, so this is exact up to float rounding (tests/test_official_remac.py).
Training keeps the hooked form: its gradient needs A and B.

The fused policy is an inference layout of the trained weights, not new weights: it records
the fingerprint of the gated model it was built from (``checkpoint.policy_fingerprint``), so
the server's handshake and an A2C2 head trained on the run name the same policy either way.
"""

from __future__ import annotations

import torch
from peft.tuners.lora import LoraLayer
from torch import nn
from torch.nn import functional as F

from remac_ft.remac.gate import ADAPTER, RowGate, RowMask, _key


class RowGatedLinear(nn.Linear):
    """``weight``/``bias``: the base's map (the held rows); ``weight_on``/``bias_on``: the
    adapted map (every other token). Tokens are chosen by ``holder.on(x, kind)``."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor | None, weight_on: torch.Tensor,
                 bias_on: torch.Tensor, kind: str, holder: RowMask):
        out_f, in_f = weight.shape
        super().__init__(in_f, out_f, bias=bias is not None, device=weight.device, dtype=weight.dtype)
        with torch.no_grad():
            self.weight.copy_(weight)
            if bias is not None:
                self.bias.copy_(bias)
        self.weight_on = nn.Parameter(weight_on.detach().clone(), requires_grad=False)
        self.bias_on = nn.Parameter(bias_on.detach().clone(), requires_grad=False)
        self.requires_grad_(False)
        self.kind = kind
        self.__dict__["holder"] = holder  # shared by every layer of the policy; not a submodule

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        on = F.linear(x, self.weight_on, self.bias_on)
        if self.holder.mask is None:  # no held row in this call
            return on
        span = self.holder.held_span(x, self.kind)
        if span is None:  # rows held differently across the batch: both maps, chosen per token
            return torch.where(self.holder.on(x, self.kind), on, F.linear(x, self.weight, self.bias))
        a, b = span  # one delay for the whole batch: only the held block takes the base's map
        if b > a:
            on[:, a:b] = F.linear(x[:, a:b], self.weight, self.bias)
        return on

    def extra_repr(self) -> str:
        return super().extra_repr() + f", gated={self.kind}"


@torch.no_grad()
def fuse_gated(peft_model, gate: RowGate, source_fingerprint: str | None = None):
    """The gated ``peft_model`` as a plain policy of its own class with ``RowGatedLinear``
    layers (consumes ``peft_model``: its LoRA layers are merged in place)."""
    policy = peft_model.base_model.model
    lora = {n: m for n, m in policy.named_modules() if isinstance(m, LoraLayer) and ADAPTER in m.lora_A}
    parts = {}
    for n, kind in gate.layout.items():
        layer = lora[n]
        if layer.lora_B[ADAPTER].bias is not None or getattr(layer, "use_dora", {}).get(ADAPTER, False):
            raise ValueError(f"{n}: fuse_gated folds plain LoRA (no lora_bias, no DoRA); this adapter has more")
        base = layer.base_layer
        a, b = layer.lora_A[ADAPTER].weight, layer.lora_B[ADAPTER].weight
        s = layer.scaling[ADAPTER]
        proj = gate.proj[_key(n)] if _key(n) in gate.proj else None
        shift = s * (b @ (a @ (proj.weight[:, 0] + proj.bias))) if proj is not None else 0.0
        bias = base.bias.detach().clone() if base.bias is not None else None
        bias0 = bias if bias is not None else torch.zeros(base.out_features, device=a.device, dtype=a.dtype)
        parts[n] = (base.weight.detach().clone(), bias, bias0 + shift, kind)
    gate.remove()
    merged = peft_model.merge_and_unload()  # every LoRA layer folded: W + s B A
    holder = gate.row_mask  # the one predict_chunk / training_terms already route the delay into
    for n, (w, bias, bias_on, kind) in parts.items():
        parent_name, _, attr = n.rpartition(".")
        parent = merged.get_submodule(parent_name) if parent_name else merged
        folded = getattr(parent, attr)
        setattr(parent, attr, RowGatedLinear(w, bias, folded.weight, bias_on, kind, holder))
    merged.__dict__.pop("row_gate", None)  # its hooks are gone; the delay routing stays
    merged.__dict__["row_mask"] = holder
    if source_fingerprint is not None:
        merged.__dict__["source_fingerprint"] = source_fingerprint
    return merged.eval().requires_grad_(False)
