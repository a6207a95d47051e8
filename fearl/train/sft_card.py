"""Model-card text of ``fearl train sft``: the procedure's name, each SFT stage's held-out figures and
what the for-all-z certificate means for the structured Module C's layout."""

from __future__ import annotations

from fearl.policy.structured import LAYOUTS


#: the heading and header rows of the "SFT stages (held out)" table
STAGE_TABLE_HEAD = ("## SFT stages (held out)", "",
                    "| stage | held-out data | figure | trained | predicting the training mean |", "|---|---|---|---|---|")


def _accuracy(acc: float | None) -> str:
    return "-" if acc is None else f"{100 * acc:.1f} %"


def procedure_name(dagger_rounds: int | None, ppo_steps: int, head_from: str | None = None) -> str:
    """What ran on Module S after the SFT stages (``dagger_rounds``: ``None`` = no warm stage;
    ``head_from``: the folder whose Module S it started from), e.g. ``"sft -> dagger (frozen Module C)"``."""
    parts = ["sft"]
    if head_from is not None:
        parts.append(f"Module S of {head_from}")
    if dagger_rounds is not None:
        parts.append("dagger" if dagger_rounds > 0 else "imitation")
    if ppo_steps:
        parts.append("ppo")
    return " -> ".join(parts) + " (frozen Module C)"


def notes(text_res: dict, vision_res: dict, env: str = "indoor", layout: str = "indoor") -> list[str]:
    """Markdown for the card: each SFT stage's held-out figures and what the certificate means here
    (``layout``: the structured Module C's)."""
    h, m = vision_res["held_out"], vision_res["held_out_predict_mean"]
    acc = text_res["held_out_accuracy"]
    if env == "outdoor":
        return outdoor_notes(text_res, h, m, LAYOUTS[layout].z_layout)
    if env == "playground":
        return playground_notes(text_res, h, m, LAYOUTS[layout].z_layout)
    name, layout = layout, LAYOUTS[layout].z_layout
    extra = {
        "indoor_bearing": ["", "This is FEARL's `indoor_bearing` layout, not the paper's: Module C hands over the "
                           "instructed goal in the robot's frame, computed from its own estimates."],
        "indoor_waypoint": ["", "This is FEARL's `indoor_waypoint` layout, not the paper's: Module C also plans. It "
                            "reads the occupancy off the image, refines the ViT's pose on that map with the LiDAR "
                            "scan, and runs the scripted expert's grid search from its own goal estimate "
                            "(`fearl.policy.waypoint`, not learned). It hands over the next point of that plan in "
                            "the robot's frame. The certificate is unaffected: it holds for every z, whatever "
                            "the planner outputs."],
    }.get(name, [])
    return [
        *STAGE_TABLE_HEAD,
        f"| language (LoRA) instruction -> goal | {text_res['held_out_instructions']} instructions from templates "
        f"{text_res['held_out_templates']} never trained on | accuracy | "
        f"{_accuracy(acc)} | 33.3 % (chance) |",
        f"| ViT image -> goal centres | {vision_res['held_out_images']} views of unseen layouts | mean error | "
        f"{h['goal_centre_error_m']:.3f} m | {m['goal_centre_error_m']:.3f} m |",
        f"| ViT image -> robot position | same | mean error | {h['position_error_m']:.3f} m | "
        f"{m['position_error_m']:.3f} m |",
        f"| ViT image -> yaw | same | mean circular error | {h['yaw_error_deg']:.1f} deg | {m['yaw_error_deg']:.1f} deg |",
        "",
        "## What the for-all-z certificate means here", "",
        f"z = [{layout}] is read from the robot pose and the goals, so to a "
        "for-all-z verifier z is an arbitrary pose, goal and goal layout. Indoor's safety input s is the LiDAR "
        "(11 ranges), not the pose, so the certificate is sound and meaningful: a certified "
        "LiDAR box is one where Module S's action is safe for EVERY value Module C could output -- a wrong goal, "
        "a mislocalised robot, garbage. The guarantee therefore does not depend on the SFT accuracy above; the "
        "SFT accuracy only affects task success.",
    ] + extra


def outdoor_notes(text_res: dict, h: dict, m: dict, z_layout: str) -> list[str]:
    """:func:`sft_notes` for the Outdoor layouts (targets only; ``s`` is the pose)."""
    acc = text_res["held_out_accuracy"]
    return [
        *STAGE_TABLE_HEAD,
        f"| language (LoRA) instruction -> target | {text_res['held_out_instructions']} instructions from templates "
        f"{text_res['held_out_templates']} never trained on | accuracy | "
        f"{_accuracy(acc)} | 33.3 % (chance) |",
        f"| ViT bird's-eye image -> target centres | views of unseen layouts | mean error (90th percentile) | "
        f"{h['goal_centre_error_m']:.3f} m ({h.get('goal_centre_error_p90_m', float('nan')):.3f} m) | "
        f"{m['goal_centre_error_m']:.3f} m |",
        "",
        "## What the for-all-z certificate means here", "",
        f"z = [{z_layout}] carries the targets only; the pose is the safety input "
        "s = (x/16, y/16, (psi + pi)/(2 pi)), as in the paper's Outdoor properties. A "
        "certified pose box is one where Module S's action is safe for EVERY value Module C could output -- any "
        "instruction, any (mis)localised target. The guarantee does not depend on the SFT accuracy above; the "
        "SFT accuracy only affects task success.",
    ]


def playground_notes(text_res: dict, h: dict, m: dict, z_layout: str) -> list[str]:
    """:func:`notes` for the Playground planner layout (``s`` is the agent position)."""
    acc = text_res["held_out_accuracy"]
    return [
        *STAGE_TABLE_HEAD,
        f"| language (LoRA) instruction -> goal | {text_res['held_out_instructions']} of the paper's prompts "
        f"(index {text_res['held_out_templates']} of each goal's ten) never trained on | accuracy | "
        f"{_accuracy(acc)} | 33.3 % (chance) |",
        f"| ViT image -> goal centres | views of unseen layouts | mean error (90th percentile) | "
        f"{h['goal_centre_error_px']:.1f} px ({h['goal_centre_error_p90_px']:.1f} px) | "
        f"{m['goal_centre_error_px']:.1f} px |",
        "",
        "## This Module C plans", "",
        "This is FEARL's `playground_plan` layout, not the paper's 64-D context. The learned parts (the language "
        "model with LoRA, the ViT) estimate the instructed goal's centre; non-learned code "
        "(`fearl.policy.playground_plan`) moves that estimate onto the nearest goal disc seen in the image, reads "
        "the obstacles off the image, and runs the scripted expert's lattice search on that estimate of the "
        "layout from the agent's position `s`. Nothing reads the simulator's state.",
        "",
        "## What the for-all-z certificate means here", "",
        f"z = [{z_layout}]. The safety input is the agent's position s = (x, y) / 1048, as in the paper's "
        "Playground properties. A certified box of s is one where Module S's action is safe for EVERY value "
        "Module C could output -- a wrong goal, a wrong plan, garbage. The guarantee does not depend on the SFT "
        "accuracy above or on the planner; they only affect task success.",
    ]
