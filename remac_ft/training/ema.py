"""EMA of the trained weights as a Lightning callback (the released REMAC code evaluates its
EMA weights, decay 0.999).

After every optimiser step the shadow becomes ``decay * shadow + (1 - decay) * weight`` for
each trainable parameter. The Lightning checkpoints keep the raw weights and the shadow (a
resumed run continues both); once training ends the caller copies the shadow into the
weights (``copy_to``) before it saves the adapter, so what is saved and evaluated is the EMA.
"""

from __future__ import annotations

import lightning as L
import torch


class EMA(L.Callback):
    def __init__(self, decay: float):
        if not 0.0 < float(decay) < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
        self.decay = float(decay)
        self.shadow: dict[str, torch.Tensor] = {}

    @staticmethod
    def _params(module) -> dict[str, torch.nn.Parameter]:
        return {n: p for n, p in module.named_parameters() if p.requires_grad}

    def on_fit_start(self, trainer, module):
        for n, p in self._params(module).items():
            if n not in self.shadow:  # a resumed run brought its shadow in load_state_dict
                self.shadow[n] = p.detach().clone()
            else:
                self.shadow[n] = self.shadow[n].to(p.device)

    @torch.no_grad()
    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
        for n, p in self._params(module).items():
            self.shadow[n].mul_(self.decay).add_(p.detach(), alpha=1.0 - self.decay)

    @torch.no_grad()
    def copy_to(self, module) -> None:
        for n, p in self._params(module).items():
            p.copy_(self.shadow[n])

    def state_dict(self):
        return {"decay": self.decay, "shadow": {k: v.cpu() for k, v in self.shadow.items()}}

    def load_state_dict(self, state):
        self.shadow = dict(state["shadow"])
