"""ViT image encoder conditioned on the instruction (``transformers`` ``ViTModel``).

The instruction embedding, projected to the ViT width, is inserted as one
extra token after ``[CLS]`` (and, with ``condition = "token+add"``, added to
every token); the feature is the ``[CLS]`` output or, with ``readout =
"tokens"``, every patch token's output flattened.  So the ViT can attend to
the goal the instruction names (Playground's three coloured discs).  Default:
random init from :class:`~fearl.policy.config.VisionConfig` (no ViT weights
are available offline); ``backbone = "<folder>"`` loads
``ViTModel.from_pretrained(folder)``.

Why the non-default modes exist (measured on Playground, 41k labelled views,
one CPU thread): a random-init ViT with ``2x - 1`` pixels and the ``[CLS]``
readout did not learn the instructed goal's position at all in 8 epochs (test
MSE stayed at the label variance, 0.19), while with background-subtracted
pixels, the patch-token readout and the added instruction it reached MSE 0.01
and 95.5 % per-step agreement with the expert's action set after 2 epochs.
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
        if (cfg.pixels, cfg.readout, cfg.condition) != ("signed", "cls", "token"):
            self.source += f" (pixels {cfg.pixels}, readout {cfg.readout}, instruction {cfg.condition})"
        width = int(self.vit.config.hidden_size)
        self.image_size = int(self.vit.config.image_size)
        self.patches = (self.image_size // int(self.vit.config.patch_size)) ** 2
        self.dim = width * self.patches if cfg.readout == "tokens" else width
        self.cond = nn.Linear(cond_dim, width)

    def forward(self, images: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``images`` ``(B, 3, H, W)`` in ``[0, 1]`` (or ``(B, H, W, 3)`` uint8), ``cond`` ``(B, cond_dim)``.

        Returns:
            ``(B, dim)`` features: the ``[CLS]`` output, or every patch token's (``readout``).
        """
        if images.dtype == torch.uint8:
            images = images.permute(0, 3, 1, 2).float() / 255.0
        if images.shape[-1] != self.image_size:
            images = nn.functional.interpolate(images, size=(self.image_size, self.image_size), mode="bilinear",
                                               align_corners=False)
        if self.cfg.pixels == "background":
            images = images - images.flatten(2).median(dim=2).values[:, :, None, None]
        else:
            images = images * 2.0 - 1.0
        x = self.vit.embeddings(images)
        c = self.cond(cond).unsqueeze(1)
        x = torch.cat([x[:, :1], c, x[:, 1:]], dim=1)
        if self.cfg.condition == "token+add":
            x = x + c
        for layer in self.vit.layers:
            x = layer(x, None)
        x = self.vit.layernorm(x)
        return x[:, 2:].flatten(1) if self.cfg.readout == "tokens" else x[:, 0]
