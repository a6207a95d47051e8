"""Module C: instruction + image -> context ``z = tanh(W h + b)`` in ``[-1, 1]^d_c``.

``h`` is the ViT's feature of the image read together with the instruction
embedding (its ``[CLS]`` output or its patch tokens), plus, with
``VisionConfig.ego``, the patch tokens of a second view centred on the agent,
which is why the call is ``module_c(images, texts, s)`` (:mod:`fearl.policy.vision`).  A saved Module C is a
folder: ``module_c.json`` (config, LoRA settings, where the text weights came
from) and ``module_c.safetensors`` (every weight that is not the unchanged
pretrained text backbone: the ViT, the LoRA adapters, the projections).  The
pretrained text base is re-read from its source on load, so the folder stays
small; its file digest is recorded and checked.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

import torch
from torch import nn

from fearl.config import from_mapping
from fearl.errors import ConfigError
from fearl.policy.config import LoRASettings, ModuleCConfig
from fearl.policy.lora import add_lora
from fearl.policy.text import TextEncoder
from fearl.policy.vision import VisionEncoder

CONFIG_FILE = "module_c.json"
WEIGHTS_FILE = "module_c.safetensors"


class ModuleC(nn.Module):
    """The context encoder.

    Args:
        cfg: the :class:`~fearl.policy.config.ModuleCConfig`.
    """

    def __init__(self, cfg: ModuleCConfig = ModuleCConfig()):
        super().__init__()
        self.cfg = cfg
        self.text = TextEncoder(cfg.text)
        self.vision = VisionEncoder(cfg.vision, self.text.dim)
        self.adapter = nn.Linear(self.feature_dim, cfg.d_c)
        aux_in = cfg.d_c if cfg.aux_input == "z" else self.feature_dim
        self.aux = nn.Linear(aux_in, cfg.aux_dim) if cfg.aux_dim > 0 else None
        self.lora: LoRASettings | None = None

    @property
    def d_c(self) -> int:
        return self.cfg.d_c

    @property
    def feature_dim(self) -> int:
        """Size of ``h``, the adapter's input: the backbones' features, then ``cfg.last_proposal`` slots
        for the one-hot of Module S's previous proposal (:mod:`fearl.policy.memory`)."""
        return self.vision.dim + self.cfg.last_proposal

    @property
    def z_bound(self) -> float:
        """Every ``z`` this Module C emits lies in ``[-z_bound, z_bound]^d_c`` (``tanh``: 1)."""
        return 1.0

    @property
    def reads_s(self) -> bool:
        """Whether ``z`` depends on ``s`` too (the agent-centred view); callers then pass ``s``."""
        return self.vision.ego_vit is not None

    def encode(self, images: torch.Tensor, texts: Sequence[str], s: torch.Tensor | None = None) -> torch.Tensor:
        """Features ``h``, shape ``(B, feature_dim)``; ``s`` ``(B, d_s)`` when :attr:`reads_s`.

        With ``cfg.last_proposal`` the last slots are zeros ("no previous proposal", an episode's
        first step); :class:`fearl.policy.memory.EpisodeMemory` fills them when acting.
        """
        h = self.vision(images, self.text(texts), s)
        if self.cfg.last_proposal:
            h = torch.cat([h, h.new_zeros(h.shape[0], self.cfg.last_proposal)], dim=1)
        return h

    def with_last_proposal(self, n_actions: int) -> "ModuleC":
        """This Module C reading Module S's previous proposal too (``cfg.last_proposal = n_actions``).

        The adapter (and an auxiliary head reading ``h``) gain ``n_actions`` input columns set to
        zero, so ``z`` is unchanged until they are trained.  Modifies and returns ``self``.
        """
        from dataclasses import replace

        if self.cfg.last_proposal:
            raise ConfigError(f"Module C already reads the last proposal ({self.cfg.last_proposal} actions)")
        if n_actions < 1:
            raise ConfigError(f"n_actions must be >= 1, got {n_actions}")
        self.cfg = replace(self.cfg, last_proposal=int(n_actions))
        self.adapter = _grown(self.adapter, n_actions)
        if self.aux is not None and self.cfg.aux_input == "h":
            self.aux = _grown(self.aux, n_actions)
        return self

    def forward(self, images: torch.Tensor, texts: Sequence[str], s: torch.Tensor | None = None) -> torch.Tensor:
        """``z = tanh(W h + b)``, shape ``(B, d_c)``.

        ``z`` may depend on ``s`` (:attr:`reads_s`); the certificate quantifies over every
        ``z`` in ``[-1, 1]^d_c``, so it holds whatever Module C reads.
        """
        return torch.tanh(self.adapter(self.encode(images, texts, s)))

    def forward_aux(self, images: torch.Tensor, texts: Sequence[str],
                    s: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(z, aux)``: the context and the auxiliary head's output (``None`` without one)."""
        h = self.encode(images, texts, s)
        z = torch.tanh(self.adapter(h))
        if self.aux is None:
            return z, None
        return z, self.aux(z if self.cfg.aux_input == "z" else h)

    def add_lora(self, lora: LoRASettings) -> dict[str, int]:
        """Freeze the backbones and put LoRA adapters on their attention projections.

        The agent-centred view's small random-init ViT (``VisionConfig.ego``) is no pretrained
        backbone: like the projections and the adapter it stays fully trainable.

        Returns:
            trainable LoRA parameters per backbone.
        """
        if self.lora is not None:
            raise ConfigError("Module C already has LoRA adapters")
        n = {}
        if lora.text:
            n["text"] = add_lora(self.text.model, r=lora.r, alpha=lora.alpha, dropout=lora.dropout)
        if lora.vision:
            n["vision"] = add_lora(self.vision.vit, r=lora.r, alpha=lora.alpha, dropout=lora.dropout)
        self.lora = lora
        return n

    # ---------------------------------------------------------------- files
    def _text_base_keys(self) -> set[str]:
        if self.cfg.text.backbone == "config":
            return set()  # random init: nothing to re-read, save everything
        return {k for k in self.state_dict() if k.startswith("text.model.") and "lora_" not in k}

    def save(self, folder: str | Path) -> Path:
        """Write ``module_c.json`` + ``module_c.safetensors`` into ``folder``."""
        from safetensors.torch import save_file

        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        skip = self._text_base_keys()
        state = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items() if k not in skip}
        save_file(state, str(out / WEIGHTS_FILE))
        meta = {
            "format": "fearl-module-c/1",
            "config": asdict(self.cfg),
            "lora": asdict(self.lora) if self.lora is not None else None,
            "text_source": self.text.source,
            "vision_source": self.vision.source,
            "text_base_digest": _digest({k: self.state_dict()[k] for k in sorted(skip)}) if skip else None,
            "weights_sha256": hashlib.sha256((out / WEIGHTS_FILE).read_bytes()).hexdigest(),
            "parameters": int(sum(p.numel() for p in self.parameters())),
        }
        (out / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        return out

    @classmethod
    def load(cls, folder: str | Path) -> "ModuleC":
        """Rebuild a saved Module C (eval mode).

        Raises:
            ConfigError: missing files, the weights file is not the one the config
                records (``weights_sha256``), or the pretrained text base differs
                from the one it was trained on.
        """
        src = Path(folder)
        if not (src / CONFIG_FILE).is_file() or not (src / WEIGHTS_FILE).is_file():
            raise ConfigError(f"{src} is not a Module C folder (needs {CONFIG_FILE} and {WEIGHTS_FILE})")
        meta = json.loads((src / CONFIG_FILE).read_text())
        cfg = from_mapping(ModuleCConfig, meta["config"], where=str(src / CONFIG_FILE))
        mc = cls(cfg)
        if meta.get("lora"):
            mc.add_lora(from_mapping(LoRASettings, meta["lora"], where="lora"))
        skip = mc._text_base_keys()
        if skip and meta.get("text_base_digest") != _digest({k: mc.state_dict()[k] for k in sorted(skip)}):
            raise ConfigError(f"{src}: the text backbone weights ({mc.text.source}) differ from the ones this "
                              "Module C was trained on")
        state = read_weights(src, meta)
        missing, unexpected = mc.load_state_dict(state, strict=False)
        bad = sorted(set(missing) - skip) + sorted(unexpected)
        if bad:
            raise ConfigError(f"{src}: weights do not match the config: {bad[:5]}")
        mc.eval()
        return mc


def read_weights(src: str | Path, meta: dict) -> dict[str, torch.Tensor]:
    """The tensors of ``src/module_c.safetensors``, once the file is the one ``meta`` records.

    The file is read once, hashed, and the tensors are taken from those same bytes, so the
    weights that run are the ones checked against ``meta["weights_sha256"]`` (a folder saved
    without the field is read unchecked).

    Raises:
        ConfigError: the file's sha256 differs from the recorded one (swapped or altered
            weights: a certificate and a card about this Module C would describe other weights).
    """
    from safetensors.torch import load as load_bytes

    path = Path(src) / WEIGHTS_FILE
    data = path.read_bytes()
    want = meta.get("weights_sha256")
    if want is not None:
        got = hashlib.sha256(data).hexdigest()
        if not isinstance(want, str) or got != want.strip().lower():
            raise ConfigError(f"{path}: sha256 {got[:16]}... differs from the weights_sha256 {str(want)[:16]}... "
                              f"recorded in {CONFIG_FILE} (the weights were swapped or altered: this is not the "
                              "Module C that was trained, evaluated and certified)")
    return load_bytes(data)


def _grown(layer: nn.Linear, extra: int) -> nn.Linear:
    """``layer`` with ``extra`` zero input columns appended (same outputs on the old inputs)."""
    new = nn.Linear(layer.in_features + extra, layer.out_features).to(layer.weight.dtype)
    with torch.no_grad():
        new.weight.zero_()
        new.weight[:, : layer.in_features] = layer.weight
        new.bias.copy_(layer.bias)
    new.weight.requires_grad_(layer.weight.requires_grad)
    new.bias.requires_grad_(layer.bias.requires_grad)
    return new


def _digest(state: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(state):
        h.update(k.encode())
        h.update(state[k].detach().cpu().float().numpy().tobytes())
    return h.hexdigest()
