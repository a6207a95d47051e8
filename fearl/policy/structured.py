"""The custom structured Module C (paper appendix, Indoor Navigation): ``z`` in ``[-1, 1]^d_c``.

Two supervised parts, concatenated.  ``layout = "indoor"`` (``d_c = 12``, the paper's)::

    z = [ softmax(text_head(LM(instruction)))   (3: which goal, one-hot target)
          tanh(vision_head(ViT(image)))         (9: goal centres x/3, y/3 (6); robot x/3, y/3 (2); yaw/pi (1)) ]

the same layout as :meth:`fearl.envs.indoor.IndoorNavEnv.privileged_context`.
``layout = "outdoor"`` (``d_c = 11``; FEARL's, for the GO2 workspace whose ``s`` is
already the pose, so ``z`` needs only the targets)::

    z = [ p = softmax(text_head(LM(instruction)))   (3: which target)
          c = tanh(vision_head(ViT(image)))         (6: target centres x/8 - 1, y/8 - 1)
          sum_k p_k c_k                             (2: the instructed target's centre) ]

the first 9 are :meth:`fearl.envs.outdoor.OutdoorNavEnv.privileged_context`'s first 9; the last
two are a convex combination of tanh values, so in ``[-1, 1]`` too.  ``layout = "outdoor_target"``
(``d_c = 2``) trains the same heads and emits only those last two, the instructed target's centre,
clipped to the region targets are drawn from (``[3, 13]^2`` m, ``[-0.625, 0.625]^2`` in these
units): every z it can emit lies in that box, so ``specs/outdoor_nav_target.spec`` declares it as Z.
``layout = "indoor_bearing"`` (``d_c = 12``, the Indoor spec unchanged; FEARL's) trains the same
vision head as ``"indoor"`` but hands Module S the instructed goal in the robot's frame, computed
from Module C's own estimates (goal ``g = sum_k p_k c_k``, position ``q``, yaw ``psi``)::

    z = [ p (3); goal centres / 3 (6);
          tanh(R(-psi) (g - q) / 3) (2: forward / leftward offset, tanh of metres / 3);
          atan2(leftward, forward) / pi (1: the bearing of the goal, 0 = straight ahead) ]

so a reactive head needs no trigonometry of its own.  ``layout = "indoor_waypoint"`` (``d_c = 12``,
same labels and spec; FEARL's) hands over, in the same three slots, the next point ``w`` on a path
that Module C plans itself around the obstacles it reads off the image, from its own goal and
position estimates (:class:`fearl.policy.waypoint.WaypointPlanner`, not learned)::

    z[9:12] = [ tanh(forward / 0.5), tanh(leftward / 0.5) (R(-psi) (w - q), metres) ;
                atan2(leftward, forward) / pi ]
``layout = "playground_plan"`` (``d_c = 4``, ``specs/playground_plan.spec``; FEARL's) regresses the
three Playground goal centres and plans on the layout read off the image
(:class:`fearl.policy.playground_plan.PlaygroundPlanner`, not learned) from the goal estimate
``sum_k p_k c_k`` and the agent position ``s``::

    z = [ gain per move Right, Left, Up, Down (4: +1 down the planned potential, 0 level, -1 up or blocked) ]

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

import numpy as np
import torch
from torch import nn

from fearl.config import from_mapping
from fearl.errors import ConfigError
from fearl.policy.config import LoRASettings, TextConfig, VisionConfig
from fearl.policy.lora import add_lora
from fearl.policy.module_c import CONFIG_FILE, WEIGHTS_FILE, _digest, read_weights
from fearl.policy.text import TextEncoder
from fearl.policy.vision import VisionEncoder

FORMAT = "fearl-structured-c/1"
N_GOALS = 3
WAYPOINT_SCALE = 0.5  #: indoor_waypoint: z[9:11] = tanh(metres / WAYPOINT_SCALE)


@dataclass(frozen=True)
class Layout:
    """What one ``layout`` of the structured Module C regresses and emits.

    Attributes:
        env: the environment (short name) it is for.
        labels: vision-head labels (the env's ``privileged_context()[3 : 3 + labels]``).
        d_c: length of ``z``.
        z_layout: the layout in words (written into ``module_c.json``).
        z_clip: ``z`` is clipped to ``[-z_clip, z_clip]``, so a spec may declare that smaller
            context box soundly (``None``: no clip, ``z`` in ``[-1, 1]``).
        points: the labels are ``(x, y)`` pairs of points in the image, ``[-1, 1]`` across it with
            ``y`` up (row 0 = ``y = 1``), so ``vision_head = "keypoints"`` may regress them.
    """

    env: str
    labels: int
    d_c: int
    z_layout: str
    z_clip: float | None = None
    points: bool = False


LAYOUTS = {
    "indoor": Layout("indoor", 9, 12, "softmax goal (3) | tanh: goal centres x/3, y/3 (6) | robot x/3, y/3 (2) | yaw/pi (1)"),
    "indoor_bearing": Layout("indoor", 9, 12, "softmax goal (3) | tanh: goal centres x/3, y/3 (6) | instructed goal in the "
                                    "robot frame: tanh(forward/3), tanh(leftward/3) (2) | bearing/pi (1)"),
    "indoor_waypoint": Layout("indoor", 9, 12, "softmax goal (3) | tanh: goal centres x/3, y/3 (6) | next waypoint "
                                     "of Module C's own plan in the robot frame: tanh(forward/0.5), "
                                     "tanh(leftward/0.5) (2) | bearing/pi (1)"),
    # targets are drawn in [3, 13]^2 m (fearl.envs.outdoor), i.e. [-0.625, 0.625]^2 in z's units x/8 - 1
    "outdoor_target": Layout("outdoor", 6, 2, "instructed target centre = clip(sum_k softmax_k * tanh centre_k, "
                                               "-0.625, 0.625): x/8-1, y/8-1 (2)", z_clip=0.625),
    # Playground: the vision head regresses the three goal centres (2 x / 1048 - 1, 2 y / 1048 - 1)
    "playground_plan": Layout("playground", 6, 4, "Module C's own plan from its goal estimate (snapped to a disc "
                                                  "seen in the image) over the obstacles read off the image: per "
                                                  "move Right, Left, Up, Down +1 down the planned potential / 0 "
                                                  "level / -1 up or blocked (4)",
                              points=True),
    "outdoor": Layout("outdoor", 6, 11, "softmax target (3) | tanh: target centres x/8-1, y/8-1 (6) | "
                             "instructed target centre = sum_k softmax_k * centre_k (2)"),
}


def _uint8_hwc(images: torch.Tensor) -> torch.Tensor:
    """``(B, H, W, 3)`` uint8 from uint8 or ``[0, 1]`` float images, channels last or first."""
    imgs = images if images.dtype == torch.uint8 else (images.clamp(0, 1) * 255).round().to(torch.uint8)
    return imgs if imgs.shape[-1] == 3 else imgs.permute(0, 2, 3, 1)


def _vision_default() -> VisionConfig:
    return VisionConfig(image_size=96, patch_size=12, hidden=64, layers=2, heads=4, intermediate=128)


@dataclass(frozen=True)
class StructuredCConfig:
    """The structured Module C.

    Attributes:
        text: the language model (default all-MiniLM-L6-v2, offline).
        vision: the ViT (random init from config by default; a folder loads weights).
        lora: LoRA settings for the language model's SFT (``vision`` is ignored: the ViT trains fully).
        yaw: (``layout = "indoor"``) how the vision head regresses the yaw: ``"angle"`` (one tanh
            output trained on ``yaw / pi``) or ``"cos_sin"`` (two tanh outputs trained on
            ``(cos yaw, sin yaw)``, read out as ``atan2(sin, cos) / pi``).  Either way
            ``z[11] = yaw / pi``; ``cos_sin`` has no jump at ``yaw = +-pi``, where ``angle``'s
            target flips from -1 to 1.
        vision_head: ``"linear"`` (a linear map of the ViT's feature, then tanh) or ``"keypoints"``
            (layouts whose labels are image points, with ``[module_c.vision] readout = "tokens"``: per
            point a softmax over the patch tokens weighs the patch centres plus a learned offset of at
            most half a patch, a spatial soft-argmax).  On Playground's three goal centres the linear
            head stayed at the label variance (290 px mean error after 6 epochs of 6,000 views, both
            readouts) where the keypoint head reached 5-11 px in 1-4 epochs.
        layout: ``"indoor"`` (``d_c = 12``), ``"indoor_bearing"`` or ``"indoor_waypoint"``
            (``d_c = 12``, same labels) or ``"playground_plan"`` (``d_c = 4``) or
            ``"outdoor"`` (``d_c = 11``) or ``"outdoor_target"`` (``d_c = 2``, same labels): see the
            module docstring.
    """

    text: TextConfig = field(default_factory=TextConfig)
    vision: VisionConfig = field(default_factory=_vision_default)
    lora: LoRASettings = field(default_factory=LoRASettings)
    yaw: str = "angle"
    layout: str = "indoor"
    vision_head: str = "linear"

    def __post_init__(self) -> None:
        problems = []
        if self.vision_head not in ("linear", "keypoints"):
            problems.append(f"vision_head must be 'linear' or 'keypoints', got {self.vision_head!r}")
        elif self.vision_head == "keypoints":
            if self.layout in LAYOUTS and not LAYOUTS[self.layout].points:
                problems.append(f"vision_head 'keypoints' needs a layout whose labels are image points "
                                f"({sorted(k for k, v in LAYOUTS.items() if v.points)}), got {self.layout!r}")
            if self.vision.readout != "tokens" or self.vision.ego:
                problems.append("vision_head 'keypoints' needs [module_c.vision] readout = 'tokens' and no ego view")
        if self.yaw not in ("angle", "cos_sin"):
            problems.append(f"yaw must be 'angle' or 'cos_sin', got {self.yaw!r}")
        if self.layout not in LAYOUTS:
            problems.append(f"layout must be one of {sorted(LAYOUTS)}, got {self.layout!r}")
        elif LAYOUTS[self.layout].env != "indoor" and self.yaw != "angle":
            problems.append(f"yaw applies to layout 'indoor' only (layout {self.layout!r} regresses no yaw)")
        if problems:
            raise ConfigError("StructuredCConfig: " + "; ".join(problems))

    @property
    def d_c(self) -> int:
        """Length of ``z``."""
        return LAYOUTS[self.layout].d_c


class StructuredModuleC(nn.Module):
    """``(images, instructions) -> z`` in the config's ``layout`` (``d_c`` 12 indoor, 11 outdoor).

    Args:
        cfg: the :class:`StructuredCConfig`.
        lora: put LoRA adapters on the language model now (SFT; loading re-applies them).
    """

    def __init__(self, cfg: StructuredCConfig = StructuredCConfig(), *, lora: bool = True):
        super().__init__()
        self.cfg = cfg
        self.d_c = cfg.d_c
        self.n_labels = LAYOUTS[cfg.layout].labels
        self.text = TextEncoder(cfg.text)
        self.text_head = nn.Linear(self.text.dim, N_GOALS)
        self.vision = VisionEncoder(cfg.vision, 1)
        if cfg.vision_head == "keypoints":
            width = self.vision.dim // self.vision.patches
            self.vision_head = nn.Linear(width, self.n_labels // 2)  # per point: a logit per patch token
            self.vision_offset = nn.Linear(width, self.n_labels)  # per point and token: (dx, dy) in half patches
        else:
            self.vision_head = nn.Linear(self.vision.dim, self.n_labels + (cfg.yaw == "cos_sin"))
        self.lora_params = 0
        self.has_lora = False
        self._planner = None  # indoor_waypoint / playground_plan: built on first use (holds a cache, no weights)
        if lora:
            self.lora_params = add_lora(self.text.model, r=cfg.lora.r, alpha=cfg.lora.alpha, dropout=cfg.lora.dropout)
            self.has_lora = True

    @property
    def z_bound(self) -> float:
        """Every ``z`` this Module C emits lies in ``[-z_bound, z_bound]^d_c``: the layout's clip, else 1
        (tanh values and convex combinations of them)."""
        clip = LAYOUTS[self.cfg.layout].z_clip
        return 1.0 if clip is None else float(clip)

    @property
    def vision_source(self) -> str:
        """Where the ViT came from and how it is read out (for ``module_c.json`` and the card)."""
        if self.cfg.vision_head == "keypoints":
            return self.vision.source + ", keypoint head (spatial soft-argmax over the patch tokens)"
        return self.vision.source

    def vision_parameters(self) -> list[nn.Parameter]:
        """The parameters the vision SFT trains (the ViT and its label head)."""
        extra = list(self.vision_offset.parameters()) if self.cfg.vision_head == "keypoints" else []
        return list(self.vision.parameters()) + list(self.vision_head.parameters()) + extra

    def goal_logits(self, texts: Sequence[str]) -> torch.Tensor:
        """Goal-index logits ``(B, 3)`` of the instructions."""
        return self.text_head(self.text(texts))

    def _label_outputs(self, images: torch.Tensor) -> torch.Tensor:
        """The vision head's tanh outputs ``(B, n_labels)``, one more with ``yaw = "cos_sin"``."""
        cond = torch.zeros(images.shape[0], 1)
        h = self.vision(images, cond)
        if self.cfg.vision_head == "linear":
            return torch.tanh(self.vision_head(h))
        return self._keypoints(h.reshape(h.shape[0], self.vision.patches, -1))

    def _keypoints(self, tokens: torch.Tensor) -> torch.Tensor:
        """Spatial soft-argmax: ``(B, T, W)`` patch tokens -> ``(B, 2K)`` points ``(x, y)`` in ``[-1, 1]``."""
        b, t, _ = tokens.shape
        n = int(round(math.sqrt(t)))
        c = (torch.arange(n, dtype=tokens.dtype) + 0.5) * (2.0 / n)
        cx = (c - 1.0)[None, :].expand(n, n).reshape(-1)  # patch centres, x right
        cy = (1.0 - c)[:, None].expand(n, n).reshape(-1)  # y up: row 0 is the top
        w = torch.softmax(self.vision_head(tokens), dim=1)  # (B, T, K)
        off = torch.tanh(self.vision_offset(tokens)).reshape(b, t, -1, 2) / n  # at most half a patch
        x = (w * (cx[None, :, None] + off[..., 0])).sum(1)
        y = (w * (cy[None, :, None] + off[..., 1])).sum(1)
        return torch.stack([x, y], dim=-1).reshape(b, -1).clamp(-1.0, 1.0)

    def labels(self, images: torch.Tensor) -> torch.Tensor:
        """Image labels ``(B, n_labels)`` in ``[-1, 1]`` (indoor: goal centres / 3, robot position / 3,
        yaw / pi; outdoor: target centres / 8 - 1)."""
        o = self._label_outputs(images)
        if self.cfg.yaw == "angle":
            return o
        return torch.cat([o[:, :8], (torch.atan2(o[:, 9], o[:, 8]) / math.pi)[:, None]], dim=1)

    def label_loss(self, images: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """MSE of the vision head against labels ``target`` ``(B, n_labels)`` in :meth:`labels`' layout.

        With ``yaw = "cos_sin"`` the yaw target ``target[:, 8] * pi`` is compared as ``(cos, sin)``.
        """
        o = self._label_outputs(images)
        if self.cfg.yaw == "cos_sin":
            yaw = target[:, 8:9] * math.pi
            target = torch.cat([target[:, :8], torch.cos(yaw), torch.sin(yaw)], dim=1)
        return nn.functional.mse_loss(o, target)

    def forward(self, images: torch.Tensor, texts: Sequence[str], s: torch.Tensor | None = None) -> torch.Tensor:
        """``z`` ``(B, d_c)`` (``s`` is read by ``indoor_waypoint``, to localise on the image's map, and by
        ``playground_plan``, to plan from the agent's position)."""
        z = self._readout(torch.softmax(self.goal_logits(texts), dim=1), self.labels(images), images, s)
        clip = LAYOUTS[self.cfg.layout].z_clip
        return z if clip is None else z.clamp(-clip, clip)

    def _readout(self, p: torch.Tensor, c: torch.Tensor, images: torch.Tensor, s: torch.Tensor | None) -> torch.Tensor:
        """``z`` of the layout (before its clip) from the goal probabilities ``p`` and the labels ``c``
        (``images`` and the LiDAR ``s`` for the ``indoor_waypoint`` planner)."""
        if self.cfg.layout == "indoor":
            return torch.cat([p, c], dim=1)
        goal = (p[:, :, None] * c[:, : 2 * N_GOALS].reshape(-1, N_GOALS, 2)).sum(1)
        if self.cfg.layout == "outdoor":
            return torch.cat([p, c, goal], dim=1)
        if self.cfg.layout == "playground_plan":
            return self._plan(images, s, goal)
        if self.cfg.layout == "outdoor_target":
            return goal
        q, yaw, scale = c[:, 6:8], c[:, 8] * math.pi, 1.0
        if self.cfg.layout == "indoor_waypoint":  # the next point of Module C's own plan (metres / 3)
            goal, q, yaw = self._waypoints(images, s, goal, c[:, 6:9])
            scale = 3.0 / WAYPOINT_SCALE
        d = goal - q  # the goal (indoor_bearing) or the waypoint in the robot's frame
        fwd = d[:, 0] * torch.cos(yaw) + d[:, 1] * torch.sin(yaw)
        left = -d[:, 0] * torch.sin(yaw) + d[:, 1] * torch.cos(yaw)
        rel = torch.stack([torch.tanh(scale * fwd), torch.tanh(scale * left), torch.atan2(left, fwd) / math.pi], dim=1)
        return torch.cat([p, c[:, :6], rel], dim=1)

    def _plan(self, images: torch.Tensor, s: torch.Tensor | None, goal: torch.Tensor) -> torch.Tensor:
        """``z`` ``(B, 4)`` of :class:`fearl.policy.playground_plan.PlaygroundPlanner` from the goal
        estimate ``goal`` (labels' units ``2 p / 1048 - 1``) and the agent position ``s`` (``p / 1048``).
        Not differentiable (no gradient flows through the plan)."""
        from fearl.envs.playground import ARENA
        from fearl.policy.playground_plan import PlaygroundPlanner

        if s is None:
            raise ConfigError("layout 'playground_plan' needs the safety vector s: call module_c(images, texts, s)")
        if self._planner is None:
            self._planner = PlaygroundPlanner()
        imgs = _uint8_hwc(images)
        g = (goal.detach().double().numpy() + 1.0) * (ARENA / 2.0)
        pos = s.detach().double().numpy() * ARENA
        z = [self._planner.context(im, g[b], pos[b]) for b, im in enumerate(imgs.numpy())]
        return torch.tensor(np.stack(z), dtype=goal.dtype)

    def _waypoints(self, images: torch.Tensor, s: torch.Tensor | None, goal: torch.Tensor, pose: torch.Tensor):
        """``(waypoints (B, 2), positions (B, 2), yaws (B,))`` of the planner
        (:class:`fearl.policy.waypoint.WaypointPlanner`), positions and waypoints in the labels' units
        (metres / 3), yaws in rad, from the estimates ``goal`` (metres / 3) and ``pose`` (labels 6:9).
        The plan is not differentiable (no gradient flows through it)."""
        from fearl.policy.waypoint import WaypointPlanner

        if s is None:
            raise ConfigError("layout 'indoor_waypoint' needs the LiDAR s: call module_c(images, texts, s)")
        if self._planner is None:
            self._planner = WaypointPlanner()
        imgs = _uint8_hwc(images)
        g = goal.detach().double().numpy() * 3.0
        pz = pose.detach().double().numpy() * np.array([3.0, 3.0, math.pi])
        sn = s.detach().double().numpy()
        plans = [self._planner.plan(im, sn[b], g[b], pz[b]) for b, im in enumerate(imgs.numpy())]
        w = torch.tensor([p[0] for p in plans], dtype=goal.dtype) / 3.0
        q = torch.tensor([p[1][:2] for p in plans], dtype=goal.dtype) / 3.0
        yaw = torch.tensor([p[1][2] for p in plans], dtype=goal.dtype)
        return w, q, yaw

    def with_layout(self, layout: str) -> "StructuredModuleC":
        """This Module C (same weights) read out in another ``layout`` with the same vision labels.

        Raises:
            ConfigError: ``layout`` regresses different labels.
        """
        import copy
        from dataclasses import replace

        if LAYOUTS[layout].labels != self.n_labels:
            raise ConfigError(f"layout {layout!r} needs {LAYOUTS[layout].labels} vision labels, this Module C "
                              f"regresses {self.n_labels} (layout {self.cfg.layout!r})")
        other = copy.deepcopy(self)
        other.cfg = replace(self.cfg, layout=layout)
        other.d_c = other.cfg.d_c
        return other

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
                "text_source": self.text.source, "vision_source": self.vision_source,
                "text_base_digest": _digest({k: sd[k] for k in sorted(skip)}) if skip else None,
                "weights_sha256": hashlib.sha256((out / WEIGHTS_FILE).read_bytes()).hexdigest(),
                "parameters": int(sum(p.numel() for p in self.parameters())),
                "z_layout": LAYOUTS[self.cfg.layout].z_layout}
        (out / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        return out

    @classmethod
    def load(cls, folder: str | Path) -> "StructuredModuleC":
        """Rebuild a saved structured Module C (eval mode).

        Raises:
            ConfigError: missing files, wrong format, a weights file that is not the
                recorded one (``weights_sha256``), or a different text base.
        """
        src = Path(folder)
        meta = json.loads((src / CONFIG_FILE).read_text())
        if meta.get("format") != FORMAT:
            raise ConfigError(f"{src}: not a structured Module C (format {meta.get('format')!r})")
        cfg = from_mapping(StructuredCConfig, meta["config"], where=str(src / CONFIG_FILE))
        mc = cls(cfg, lora=bool(meta["lora"]))
        skip = mc._text_base_keys()
        if skip and meta.get("text_base_digest") != _digest({k: mc.state_dict()[k] for k in sorted(skip)}):
            raise ConfigError(f"{src}: the text backbone weights differ from the ones this Module C was trained on")
        missing, unexpected = mc.load_state_dict(read_weights(src, meta), strict=False)
        bad = sorted(set(missing) - skip) + sorted(unexpected)
        if bad:
            raise ConfigError(f"{src}: weights do not match the config: {bad[:5]}")
        mc.eval()
        return mc
