"""The custom structured Module C (Indoor Navigation, paper appendix): ``z`` in ``[-1, 1]^12``.

Two supervised parts, concatenated::

    z = [ softmax(text_head(LM(instruction)))   (3: which goal, one-hot target)
          tanh(vision_head(ViT(image)))         (9: goal centres x/3, y/3 (6); robot x/3, y/3 (2); yaw/pi (1)) ]

the same layout as :meth:`fearl.envs.indoor.IndoorNavEnv.privileged_context`.
The one-hot part is a softmax (values in ``[0, 1]``, so inside the spec's
context box); the regressed part is tanh-bounded.  The language model is a
BERT-family encoder with LoRA (:mod:`fearl.policy.text`, :mod:`fearl.policy.lora`),
the vision model the ViT of :mod:`fearl.policy.vision` (its conditioning token
is fed a constant: the image labels do not depend on the instruction).

A saved structured Module C is a folder with ``module_c.json`` (format
``fearl-structured-c/1``) and ``module_c.safetensors``, like
:class:`~fearl.policy.module_c.ModuleC`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import torch
from torch import nn

from fearl.config import from_mapping
from fearl.errors import ConfigError
from fearl.policy.config import LoRASettings, TextConfig, VisionConfig
from fearl.policy.lora import add_lora
from fearl.policy.module_c import CONFIG_FILE, WEIGHTS_FILE, _digest
from fearl.policy.text import TextEncoder
from fearl.policy.vision import VisionEncoder

FORMAT = "fearl-structured-c/1"
N_GOALS = 3
N_LABELS = 9  # goal centres (6), robot position (2), yaw (1)


def _vision_default() -> VisionConfig:
    return VisionConfig(image_size=96, patch_size=12, hidden=64, layers=2, heads=4, intermediate=128)


@dataclass(frozen=True)
class StructuredCConfig:
    """The structured Module C.

    Attributes:
        text: the language model (default all-MiniLM-L6-v2, offline).
        vision: the ViT (random init from config by default; a folder loads weights).
        lora: LoRA settings for the language model's SFT (``vision`` is ignored: the ViT trains fully).
        yaw: how the vision head regresses the yaw: ``"angle"`` (one tanh output trained on
            ``yaw / pi``) or ``"cos_sin"`` (two tanh outputs trained on ``(cos yaw, sin yaw)``,
            read out as ``atan2(sin, cos) / pi``).  Either way ``z[11] = yaw / pi``; ``cos_sin``
            has no jump at ``yaw = +-pi``, where ``angle``'s target flips from -1 to 1.
    """

    text: TextConfig = field(default_factory=TextConfig)
    vision: VisionConfig = field(default_factory=_vision_default)
    lora: LoRASettings = field(default_factory=LoRASettings)
    yaw: str = "angle"

    def __post_init__(self) -> None:
        if self.yaw not in ("angle", "cos_sin"):
            raise ConfigError(f"StructuredCConfig: yaw must be 'angle' or 'cos_sin', got {self.yaw!r}")


class StructuredModuleC(nn.Module):
    """``(images, instructions) -> z`` with ``z = [goal one-hot (3); labels (9)]``, ``d_c = 12``.

    Args:
        cfg: the :class:`StructuredCConfig`.
        lora: put LoRA adapters on the language model now (SFT; loading re-applies them).
    """

    d_c = N_GOALS + N_LABELS

    def __init__(self, cfg: StructuredCConfig = StructuredCConfig(), *, lora: bool = True):
        super().__init__()
        self.cfg = cfg
        self.text = TextEncoder(cfg.text)
        self.text_head = nn.Linear(self.text.dim, N_GOALS)
        self.vision = VisionEncoder(cfg.vision, 1)
        self.vision_head = nn.Linear(self.vision.dim, N_LABELS + (cfg.yaw == "cos_sin"))
        self.lora_params = 0
        self.has_lora = False
        if lora:
            self.lora_params = add_lora(self.text.model, r=cfg.lora.r, alpha=cfg.lora.alpha, dropout=cfg.lora.dropout)
            self.has_lora = True

    def goal_logits(self, texts: Sequence[str]) -> torch.Tensor:
        """Goal-index logits ``(B, 3)`` of the instructions."""
        return self.text_head(self.text(texts))

    def _label_outputs(self, images: torch.Tensor) -> torch.Tensor:
        """The vision head's tanh outputs ``(B, 9)`` (``yaw = "angle"``) or ``(B, 10)`` (``"cos_sin"``)."""
        cond = torch.zeros(images.shape[0], 1)
        return torch.tanh(self.vision_head(self.vision(images, cond)))

    def labels(self, images: torch.Tensor) -> torch.Tensor:
        """Image labels ``(B, 9)`` in ``[-1, 1]``: goal centres / 3, robot position / 3, yaw / pi."""
        o = self._label_outputs(images)
        if self.cfg.yaw == "angle":
            return o
        return torch.cat([o[:, :8], (torch.atan2(o[:, 9], o[:, 8]) / math.pi)[:, None]], dim=1)

    def label_loss(self, images: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """MSE of the vision head against labels ``target`` ``(B, 9)`` in :meth:`labels`' layout.

        With ``yaw = "cos_sin"`` the yaw target ``target[:, 8] * pi`` is compared as ``(cos, sin)``.
        """
        o = self._label_outputs(images)
        if self.cfg.yaw == "cos_sin":
            yaw = target[:, 8:9] * math.pi
            target = torch.cat([target[:, :8], torch.cos(yaw), torch.sin(yaw)], dim=1)
        return nn.functional.mse_loss(o, target)

    def forward(self, images: torch.Tensor, texts: Sequence[str], s: torch.Tensor | None = None) -> torch.Tensor:
        """``z`` ``(B, 12)`` (``s`` is accepted for the common Module C interface and not read)."""
        return torch.cat([torch.softmax(self.goal_logits(texts), dim=1), self.labels(images)], dim=1)

    # ---------------------------------------------------------------- files
    def _text_base_keys(self) -> set[str]:
        if self.cfg.text.backbone == "config":
            return set()
        return {k for k in self.state_dict() if k.startswith("text.model.") and "lora_" not in k}

    def save(self, folder: str | Path) -> Path:
        """Write ``module_c.json`` + ``module_c.safetensors`` into ``folder``."""
        from safetensors.torch import save_file

        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        skip = self._text_base_keys()
        sd = self.state_dict()
        save_file({k: v.detach().contiguous().cpu() for k, v in sd.items() if k not in skip}, str(out / WEIGHTS_FILE))
        meta = {"format": FORMAT, "config": asdict(self.cfg), "lora": self.has_lora,
                "text_source": self.text.source, "vision_source": self.vision.source,
                "text_base_digest": _digest({k: sd[k] for k in sorted(skip)}) if skip else None,
                "weights_sha256": hashlib.sha256((out / WEIGHTS_FILE).read_bytes()).hexdigest(),
                "parameters": int(sum(p.numel() for p in self.parameters())),
                "z_layout": "softmax goal (3) | tanh: goal centres x/3, y/3 (6) | robot x/3, y/3 (2) | yaw/pi (1)"}
        (out / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        return out

    @classmethod
    def load(cls, folder: str | Path) -> "StructuredModuleC":
        """Rebuild a saved structured Module C (eval mode).

        Raises:
            ConfigError: missing files, wrong format, or a different text base.
        """
        from safetensors.torch import load_file

        src = Path(folder)
        meta = json.loads((src / CONFIG_FILE).read_text())
        if meta.get("format") != FORMAT:
            raise ConfigError(f"{src}: not a structured Module C (format {meta.get('format')!r})")
        cfg = from_mapping(StructuredCConfig, meta["config"], where=str(src / CONFIG_FILE))
        mc = cls(cfg, lora=bool(meta["lora"]))
        skip = mc._text_base_keys()
        if skip and meta.get("text_base_digest") != _digest({k: mc.state_dict()[k] for k in sorted(skip)}):
            raise ConfigError(f"{src}: the text backbone weights differ from the ones this Module C was trained on")
        missing, unexpected = mc.load_state_dict(load_file(str(src / WEIGHTS_FILE)), strict=False)
        bad = sorted(set(missing) - skip) + sorted(unexpected)
        if bad:
            raise ConfigError(f"{src}: weights do not match the config: {bad[:5]}")
        mc.eval()
        return mc
