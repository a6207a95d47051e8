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

The optional agent-centred view (``VisionConfig.ego``) exists for the obstacles:
regressing the free distance along each move (clipped at 120 px, label
variance 0.04) from the whole image stayed at MSE 0.04 after 3 epochs, while
a 2x32 head given those four distances reaches 95 % closed-loop success
against 73 % without them (privileged features, BC + DAgger).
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
        self.whole_dim = self.dim  # the first whole_dim features come from the whole-image view
        self.cond = nn.Linear(cond_dim, width)
        self.ego_vit = None
        if cfg.ego:
            ec = ViTConfig(image_size=cfg.ego, patch_size=cfg.ego_patch, hidden_size=width,
                           num_hidden_layers=int(self.vit.config.num_hidden_layers),
                           num_attention_heads=int(self.vit.config.num_attention_heads),
                           intermediate_size=int(self.vit.config.intermediate_size), num_channels=3)
            self.ego_vit = ViTModel(ec, add_pooling_layer=False)
            self.dim += width * (cfg.ego // cfg.ego_patch) ** 2
            self.source += (f" + agent-centred view {cfg.ego} px (random init"
                            + (", with the instruction)" if cfg.ego_condition else ")"))

    def forward(self, images: torch.Tensor, cond: torch.Tensor, s: torch.Tensor | None = None) -> torch.Tensor:
        """``images`` ``(B, 3, H, W)`` in ``[0, 1]`` (or ``(B, H, W, 3)`` uint8), ``cond`` ``(B, cond_dim)``.

        Args:
            s: ``(B, d_s)`` sensors, required with the agent-centred view (``s[:, :2]`` = the
                agent's ``(x, y)`` in ``[0, 1]``, ``y`` up).

        Returns:
            ``(B, dim)`` features: the ``[CLS]`` output, or every patch token's (``readout``),
            then the agent-centred view's patch tokens (``ego``).

        Raises:
            ConfigError: the agent-centred view without ``s``.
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
        c = self.cond(cond).unsqueeze(1)
        x = _run_vit(self.vit, images, c, add=self.cfg.condition == "token+add")  # [CLS], instruction, patches
        h = x[:, 2:].flatten(1) if self.cfg.readout == "tokens" else x[:, 0]
        if self.ego_vit is None:
            return h
        if s is None:
            raise ConfigError("this vision encoder has an agent-centred view (ego > 0): it needs s")
        crop = agent_crop(images, s[:, :2].to(images.dtype), self.cfg.ego, self.cfg.ego_crop)
        if self.cfg.ego_condition:
            e = _run_vit(self.ego_vit, crop, c, add=True)[:, 2:]
        else:
            e = _run_vit(self.ego_vit, crop, None, add=False)[:, 1:]
        return torch.cat([h, e.flatten(1)], dim=1)


def _run_vit(vit, pixels: torch.Tensor, c: torch.Tensor | None, *, add: bool) -> torch.Tensor:
    """The ViT's normalised output tokens: ``[CLS]``, then the condition token ``c`` (if given; also
    added to every token with ``add``), then the patches."""
    x = vit.embeddings(pixels)
    if c is not None:
        x = torch.cat([x[:, :1], c, x[:, 1:]], dim=1)
        if add:
            x = x + c
    for layer in vit.layers:
        x = layer(x, None)
    return vit.layernorm(x)

OUTSIDE = -0.7  # what the crop reads beyond the image: about a dark wall on a light floor, after normalisation


def agent_crop(images: torch.Tensor, xy: torch.Tensor, size: int, crop: float) -> torch.Tensor:
    """A ``size`` x ``size`` bilinear crop of each (normalised) image centred on the agent.

    Args:
        images: ``(B, 3, H, W)`` normalised pixels (row 0 = the top of the scene).
        xy: ``(B, 2)`` agent position in ``[0, 1]`` (``y`` up).
        size: output side in pixels.
        crop: the crop's side as a fraction of the image side.

    Returns:
        ``(B, 3, size, size)``; pixels beyond the image read :data:`OUTSIDE`.
    """
    n = images.shape[0]
    u = (torch.arange(size, dtype=images.dtype) * 2 + 1 - size) / size * crop  # offsets, grid units
    gx = (2 * xy[:, 0:1] - 1) + u[None]
    gy = (1 - 2 * xy[:, 1:2]) + u[None]  # y up in the scene; grid rows run down like the image's
    grid = torch.stack([gx[:, None, :].expand(n, size, size), gy[:, :, None].expand(n, size, size)], dim=-1)
    out = nn.functional.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    outside = (grid.abs() > 1).any(dim=-1).unsqueeze(1).to(out.dtype)
    return out + OUTSIDE * outside
