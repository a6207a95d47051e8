"""``fearl envs``: list the environments and render an episode to PNG/GIF."""

from __future__ import annotations

from pathlib import Path

import typer

from fearl.cli.common import check_usage, console, handle_errors

app = typer.Typer(help="FEARL environments: list them, render episodes.", no_args_is_help=True)

_SHORT = {
    "playground": "fearl/Playground-v0",
    "indoor": "fearl/IndoorNav-v0",
    "indoor-mapless": "fearl/IndoorNavMapless-v0",
    "outdoor": "fearl/OutdoorNav-v0",
}


def resolve_env_id(name: str) -> str:
    """``playground`` / ``outdoor`` / ``indoor`` / ``indoor-mapless`` or a full id -> the registered id."""
    from fearl.envs import ENV_IDS
    from fearl.errors import EnvError

    env_id = _SHORT.get(name.lower(), name)
    if env_id not in ENV_IDS:
        raise EnvError(f"unknown environment {name!r}; choose one of {', '.join(list(_SHORT) + list(ENV_IDS))}")
    return env_id


def run_episode(env_id: str, seed: int, steps: int, policy: str, frames: bool = True, trail: bool = False):
    """Roll out one episode; returns ``(frames, summary dict)``.

    Args:
        env_id: registered id.
        seed: env reset seed (the random policy uses the same seed).
        steps: at most this many steps (the episode may end earlier).
        policy: ``"expert"`` or ``"random"``.
        frames: collect ``render()`` frames.
        trail: ask the env to draw the path so far (envs with a ``trail`` attribute).
    """
    import gymnasium as gym
    import numpy as np

    import fearl.envs  # noqa: F401  (registers the ids)
    from fearl.envs.experts import expert_for
    from fearl.errors import EnvError

    if policy not in ("expert", "random"):
        raise EnvError(f"--policy must be 'expert' or 'random', got {policy!r}")
    env = gym.make(env_id, render_mode="rgb_array")
    try:
        if trail and hasattr(env.unwrapped, "trail"):
            env.unwrapped.trail = True
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        expert = expert_for(env) if policy == "expert" else None
        out = [env.render()] if frames else []
        ret, n, cost = 0.0, 0, 0.0
        terminated = truncated = False
        while n < steps and not (terminated or truncated):
            a = expert.act(env) if expert is not None else int(rng.integers(env.action_space.n))
            obs, r, terminated, truncated, info = env.step(a)
            ret += r
            n += 1
            cost += info["cost"]
            if frames:
                out.append(env.render())
        fps = env.metadata.get("render_fps", 10)
        summary = {
            "env": env_id, "seed": seed, "policy": policy, "steps": n, "return": ret,
            "success": bool(info["success"]), "collision": bool(info["collision"]),
            "out_of_bounds": bool(info["out_of_bounds"]), "cost": cost, "terminated": bool(terminated),
            "truncated": bool(truncated), "instruction": env.unwrapped.instruction, "fps": fps,
        }  # fmt: skip
        return out, summary
    finally:
        env.close()


@app.command("list")
@handle_errors
def list_envs() -> None:
    """List the registered environment ids."""
    from fearl.envs import ENV_IDS

    for short, env_id in _SHORT.items():
        kw = ENV_IDS[env_id]
        typer.echo(f"{env_id:28s} ({short}; T={kw['max_episode_steps']}; {kw['entry_point']})")


@app.command("show")
@handle_errors
def show(
    env: str = typer.Argument(..., help="playground | indoor | indoor-mapless | outdoor, or a full id"),
    out: Path = typer.Option(..., "--out", "-o", help="output .png (last frame) or .gif (whole episode)"),
    seed: int = typer.Option(0, "--seed", help="reset seed"),
    steps: int = typer.Option(500, "--steps", min=0, help="at most this many steps"),
    policy: str = typer.Option("expert", "--policy", help="expert | random"),
) -> None:
    """Render one episode of ENV to a PNG or GIF."""
    from fearl.envs.render import save_frames
    from fearl.errors import EnvError

    check_usage(outputs=[("--out", out)], seed=seed)
    if out.suffix.lower() not in (".png", ".gif"):
        raise EnvError(f"unsupported image type {out.suffix!r} for {out}: use .png or .gif")
    env_id = resolve_env_id(env)
    frames, s = run_episode(env_id, seed, steps, policy, trail=out.suffix.lower() == ".png")
    path = save_frames(frames, out, fps=s["fps"])
    status = "success" if s["success"] else ("collision" if s["collision"] else
                                              ("truncated" if s["truncated"] else "stopped"))  # fmt: skip
    console().print(
        f"{env_id} seed={seed} policy={policy}: {s['steps']} steps, return {s['return']:.3f}, {status}, "
        f"cost {s['cost']:.0f}; instruction: {s['instruction']!r}\nwrote {path} ({len(frames)} frames)",
        markup=False, highlight=False,
    )
