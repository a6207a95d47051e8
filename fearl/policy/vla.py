"""The VLA Module C: a SmolVLM backbone (``transformers`` ``SmolVLMModel``) -> 2-layer MLP adapter -> ``z``.

``z = tanh(W2 relu(W1 h + b1) + b2)`` in ``[-1, 1]^d_c`` (paper: 16), where ``h``
is the language model's last hidden state at the last prompt token (the
representation before the action head of a VLA).  The prompt is the image
tokens followed by the instruction.  LoRA (r=8, alpha=16, dropout 0.05) goes on
every attention projection of the language model (``q_proj/k_proj/v_proj/o_proj``);
the vision encoder and the connector are frozen.

Backbones (:class:`VLAConfig` ``backbone``):

* ``"config"`` -- a tiny random-init SmolVLM built from the config fields
  (tests / CI; FEARL's word-level instruction tokenizer, no files);
* a local folder (e.g. ``SmolVLM2-256M-Video-Instruct`` downloaded by the user) --
  ``SmolVLMModel.from_pretrained`` + ``AutoProcessor.from_pretrained`` (the
  processor builds the image-token prompt; image splitting off).

A saved VLA Module C (format ``fearl-vla-c/1``) holds the LoRA adapters and the
adapter MLP (and, for ``"config"``, every weight); a folder backbone is re-read
from its path on load.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import torch
from torch import nn

from fearl.config import from_mapping
from fearl.errors import ConfigError
from fearl.policy.lora import add_lora
from fearl.policy.text import _tiny_tokenizer, normalise

FORMAT = "fearl-vla-c/1"
CONFIG_FILE = "module_c.json"
WEIGHTS_FILE = "module_c.safetensors"


@dataclass(frozen=True)
class VLAConfig:
    """The VLA Module C.

    Attributes:
        backbone: ``"config"`` (tiny random init from the fields below) or a local SmolVLM folder.
        d_c: context size (paper: 16).
        adapter_hidden: width of the 2-layer MLP adapter.
        lora_r, lora_alpha, lora_dropout: LoRA on the LM's attention projections.
        image_size, patch_size, scale_factor, vision_hidden, vision_layers, vision_heads,
        vision_intermediate, text_hidden, text_layers, text_heads, text_kv_heads, text_intermediate:
            the ``"config"`` SmolVLM.
        max_tokens: instruction tokens kept.
    """

    backbone: str = "config"
    d_c: int = 16
    adapter_hidden: int = 64
    lora_r: int = 8
    lora_alpha: int = 16
    lora_dropout: float = 0.05
    image_size: int = 32
    patch_size: int = 8
    scale_factor: int = 2
    vision_hidden: int = 32
    vision_layers: int = 1
    vision_heads: int = 2
    vision_intermediate: int = 64
    text_hidden: int = 32
    text_layers: int = 2
    text_heads: int = 4
    text_kv_heads: int = 2
    text_intermediate: int = 64
    max_tokens: int = 32


def tiny_smolvlm_config(cfg: VLAConfig, vocab_size: int):
    """A small ``SmolVLMConfig`` (random init) from ``cfg``; the image token is the last id."""
    from transformers import SmolVLMConfig

    vision = dict(hidden_size=cfg.vision_hidden, intermediate_size=cfg.vision_intermediate,
                  num_hidden_layers=cfg.vision_layers, num_attention_heads=cfg.vision_heads,
                  image_size=cfg.image_size, patch_size=cfg.patch_size, num_channels=3)
    text = dict(model_type="llama", hidden_size=cfg.text_hidden, intermediate_size=cfg.text_intermediate,
                num_hidden_layers=cfg.text_layers, num_attention_heads=cfg.text_heads,
                num_key_value_heads=cfg.text_kv_heads, head_dim=cfg.text_hidden // cfg.text_heads,
                vocab_size=vocab_size + 1, max_position_embeddings=256, pad_token_id=0)
    return SmolVLMConfig(vision_config=vision, text_config=text, scale_factor=cfg.scale_factor,
                         image_token_id=vocab_size, pad_token_id=0)


class VLAModuleC(nn.Module):
    """``(images, instructions) -> z`` through SmolVLM.

    Args:
        cfg: the :class:`VLAConfig`.
        lora: add the LoRA adapters now (loading re-applies them).
    """

    def __init__(self, cfg: VLAConfig = VLAConfig(), *, lora: bool = True):
        super().__init__()
        from transformers import SmolVLMModel

        self.cfg = cfg
        self.processor = None
        if cfg.backbone == "config":
            self.tokenizer = _tiny_tokenizer(cfg.max_tokens)
            self.backbone = SmolVLMModel(tiny_smolvlm_config(cfg, len(self.tokenizer)))
            self.source = "random init from config (tiny SmolVLM; NOT a pretrained VLA)"
        else:
            if not Path(cfg.backbone).is_dir():
                raise ConfigError(f"VLA backbone {cfg.backbone!r}: no such folder")
            from transformers import AutoProcessor

            self.processor = AutoProcessor.from_pretrained(cfg.backbone)
            self.backbone = SmolVLMModel.from_pretrained(cfg.backbone)
            self.source = f"from_pretrained({cfg.backbone})"
        self.backbone.vision_model.requires_grad_(False)
        self.backbone.connector.requires_grad_(False)
        h = int(self.backbone.config.text_config.hidden_size)
        self.adapter = nn.Sequential(nn.Linear(h, cfg.adapter_hidden), nn.ReLU(), nn.Linear(cfg.adapter_hidden, cfg.d_c))
        self.lora_params = 0
        if lora:
            self.lora_params = add_lora(self.backbone.text_model, r=cfg.lora_r, alpha=cfg.lora_alpha,
                                        dropout=cfg.lora_dropout)
        self.has_lora = bool(lora)

    @property
    def d_c(self) -> int:
        return self.cfg.d_c

    @property
    def z_bound(self) -> float:
        """Every ``z`` this Module C emits lies in ``[-z_bound, z_bound]^d_c`` (``tanh``: 1)."""
        return 1.0

    @property
    def device(self) -> torch.device:
        return next(self.adapter.parameters()).device

    # ---------------------------------------------------------------- inputs
    @staticmethod
    def _images01(images: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` float in ``[0, 1]`` from uint8 ``(B, H, W, 3)`` or float NCHW."""
        if images.dtype == torch.uint8:
            return images.permute(0, 3, 1, 2).float() / 255.0
        return images.float()

    def _inputs(self, images: torch.Tensor, texts: Sequence[str]) -> dict:
        img = self._images01(images)
        texts = [normalise(t) for t in texts]
        dev = self.device
        if self.processor is not None:
            arr = (img.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
            enc = self.processor(text=[f"<image>{t}" for t in texts], images=[[a] for a in arr], return_tensors="pt",
                                 padding=True, do_image_splitting=False)
            return {k: v.to(dev) for k, v in enc.items()}
        s = self.cfg.image_size
        if img.shape[-1] != s or img.shape[-2] != s:
            img = nn.functional.interpolate(img, size=(s, s), mode="bilinear", align_corners=False)
        n_img = int(self.backbone.image_seq_len)
        ids = self.tokenizer(texts, add_special_tokens=False, truncation=True, max_length=self.cfg.max_tokens)["input_ids"]
        width = n_img + max(max(len(x) for x in ids), 1)
        tok = self.backbone.config.image_token_id
        input_ids = torch.zeros(len(texts), width, dtype=torch.long)
        mask = torch.zeros(len(texts), width, dtype=torch.long)
        for i, x in enumerate(ids):
            row = [tok] * n_img + list(x)
            input_ids[i, : len(row)] = torch.tensor(row)
            mask[i, : len(row)] = 1
        return {"input_ids": input_ids.to(dev), "attention_mask": mask.to(dev),
                "pixel_values": (img * 2.0 - 1.0).unsqueeze(1).to(dev)}

    def features(self, images: torch.Tensor, texts: Sequence[str]) -> torch.Tensor:
        """The LM's last hidden state at each prompt's last token ``(B, hidden)``."""
        enc = self._inputs(images, texts)
        hid = self.backbone(**enc).last_hidden_state
        mask = enc["attention_mask"]
        last = mask.shape[1] - 1 - torch.argmax(mask.flip(1), dim=1)  # last attended position (either padding side)
        return hid[torch.arange(hid.shape[0], device=hid.device), last]

    def forward(self, images: torch.Tensor, texts: Sequence[str], s: torch.Tensor | None = None) -> torch.Tensor:
        """``z`` ``(B, d_c)`` in ``[-1, 1]`` (``s`` is accepted for the common Module C interface and not read)."""
        return torch.tanh(self.adapter(self.features(images, texts).float()))

    # ---------------------------------------------------------------- files
    def _saved_keys(self) -> list[str]:
        sd = self.state_dict()
        if self.cfg.backbone == "config":
            return list(sd)
        return [k for k in sd if not k.startswith("backbone.") or "lora_" in k]

    def save(self, folder: str | Path) -> Path:
        """Write ``module_c.json`` + ``module_c.safetensors`` (LoRA + adapter; all weights for ``"config"``)."""
        from safetensors.torch import save_file

        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        sd = self.state_dict()
        save_file({k: sd[k].detach().contiguous().cpu() for k in self._saved_keys()}, str(out / WEIGHTS_FILE))
        meta = {"format": FORMAT, "config": asdict(self.cfg), "lora": self.has_lora, "text_source": self.source,
                "vision_source": self.source,
                "weights_sha256": hashlib.sha256((out / WEIGHTS_FILE).read_bytes()).hexdigest(),
                "parameters": int(sum(p.numel() for p in self.parameters())),
                "trainable_parameters": int(sum(p.numel() for p in self.parameters() if p.requires_grad))}
        (out / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        return out

    @classmethod
    def load(cls, folder: str | Path) -> "VLAModuleC":
        """Rebuild a saved VLA Module C (eval mode).

        Raises:
            ConfigError: wrong format, a weights file that is not the recorded one
                (``weights_sha256``), or weights that do not fit.
        """
        from fearl.policy.module_c import read_weights

        src = Path(folder)
        meta = json.loads((src / CONFIG_FILE).read_text())
        if meta.get("format") != FORMAT:
            raise ConfigError(f"{src}: not a VLA Module C (format {meta.get('format')!r})")
        mc = cls(from_mapping(VLAConfig, meta["config"], where=str(src / CONFIG_FILE)), lora=bool(meta["lora"]))
        missing, unexpected = mc.load_state_dict(read_weights(src, meta), strict=False)
        bad = sorted(set(missing) & set(mc._saved_keys())) + sorted(unexpected)
        if bad:
            raise ConfigError(f"{src}: weights do not match the config: {bad[:5]}")
        mc.eval()
        return mc
