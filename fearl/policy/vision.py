"""ViT image encoder conditioned on the instruction (``transformers`` ``ViTModel``).

The instruction embedding, projected to the ViT width, is inserted as one
extra token after ``[CLS]``; the ``[CLS]`` output is the feature.  So the ViT
can attend to the goal the instruction names (Playground's three coloured
discs).  Default: random init from :class:`~fearl.policy.config.VisionConfig`
(no ViT weights are available offline); ``backbone = "<folder>"`` loads
``ViTModel.from_pretrained(folder)``.
"""

from __future__ import annotations

import os

import torch
from torch import nn

from fearl.errors import ConfigError
from fearl.policy.config import VisionConfig


class VisionEncoder(nn.Module):
    """``(images, condition) -> features``.

    Args:
        cfg: the vision config.
        cond_dim: size of the conditioning vector (the text embedding).
    """

    def __init__(self, cfg: VisionConfig, cond_dim: int):
        super().__init__()
        from transformers import ViTConfig, ViTModel

        self.cfg = cfg
        if cfg.backbone == "config":
            vc = ViTConfig(image_size=cfg.image_size, patch_size=cfg.patch_size, hidden_size=cfg.hidden,
                           num_hidden_layers=cfg.layers, num_attention_heads=cfg.heads,
                           intermediate_size=cfg.intermediate, num_channels=3)
            self.vit = ViTModel(vc, add_pooling_layer=False)
            self.source = "random init from config"
        else:
            if not os.path.isdir(cfg.backbone):
                raise ConfigError(f"vision backbone {cfg.backbone!r}: no such folder")
            self.vit = ViTModel.from_pretrained(cfg.backbone, add_pooling_layer=False)
            self.source = f"from_pretrained({cfg.backbone})"
        self.dim = int(self.vit.config.hidden_size)
        self.image_size = int(self.vit.config.image_size)
        self.cond = nn.Linear(cond_dim, self.dim)

    def forward(self, images: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``images`` ``(B, 3, H, W)`` in ``[0, 1]`` (or ``(B, H, W, 3)`` uint8), ``cond`` ``(B, cond_dim)``."""
        if images.dtype == torch.uint8:
            images = images.permute(0, 3, 1, 2).float() / 255.0
        if images.shape[-1] != self.image_size:
            images = nn.functional.interpolate(images, size=(self.image_size, self.image_size), mode="bilinear",
                                               align_corners=False)
        x = self.vit.embeddings(images * 2.0 - 1.0)
        x = torch.cat([x[:, :1], self.cond(cond).unsqueeze(1), x[:, 1:]], dim=1)
        for layer in self.vit.layers:
            x = layer(x, None)
        return self.vit.layernorm(x)[:, 0]
