"""FEARL environments (Gymnasium >= 1.0): Playground, Indoor and Outdoor Navigation.

Importing this package registers the ids below with Gymnasium (lazy string
entry points: no env module is imported until ``gymnasium.make``)::

    import fearl.envs, gymnasium as gym
    env = gym.make("fearl/Playground-v0", render_mode="rgb_array")

=============================  ==========================================  =================
id                             entry point                                 max_episode_steps
=============================  ==========================================  =================
``fearl/Playground-v0``        ``fearl.envs.playground:PlaygroundEnv``     500
``fearl/IndoorNav-v0``         ``fearl.envs.indoor:IndoorNavEnv``          500
``fearl/IndoorNavMapless-v0``  same, ``kwargs={"mapless": True}``          500
``fearl/OutdoorNav-v0``        ``fearl.envs.outdoor:OutdoorNavEnv``        40
=============================  ==========================================  =================

Gymnasium is an optional extra (``pip install fearl[envs]``): without it this
package still imports (so light modules such as
:mod:`fearl.envs.spec_monitor` work) and nothing is registered.
"""

from __future__ import annotations

from pathlib import Path

# The shipped property files (repository checkout: <repo>/specs/).
SPECS_DIR = Path(__file__).resolve().parents[2] / "specs"

ENV_IDS: dict[str, dict] = {
    "fearl/Playground-v0": {"entry_point": "fearl.envs.playground:PlaygroundEnv", "max_episode_steps": 500},
    "fearl/IndoorNav-v0": {"entry_point": "fearl.envs.indoor:IndoorNavEnv", "max_episode_steps": 500},
    "fearl/IndoorNavMapless-v0": {
        "entry_point": "fearl.envs.indoor:IndoorNavEnv",
        "max_episode_steps": 500,
        "kwargs": {"mapless": True},
    },
    "fearl/OutdoorNav-v0": {"entry_point": "fearl.envs.outdoor:OutdoorNavEnv", "max_episode_steps": 40},
}


def register_envs() -> bool:
    """Register :data:`ENV_IDS` with Gymnasium (idempotent).

    Returns:
        ``True`` if Gymnasium is installed (ids registered), else ``False``.
    """
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:
        return False
    for env_id, kw in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, **kw)
    return True


def load_env_spec(default_file: str, spec=None):
    """The safety spec an env monitors (for ``info["spec_violations"]`` and experts).

    Args:
        default_file: file name in :data:`SPECS_DIR`, e.g. ``"playground.spec"``.
        spec: ``None`` (load the shipped ``specs/<default_file>``), a path to a
            ``.spec``/``.vnnlib`` file, or an already lowered
            :class:`fearl.spec.property.Spec`.

    Returns:
        The :class:`~fearl.spec.property.Spec`.

    Raises:
        EnvError: the spec loader or the file is missing.
        SpecError: the file is invalid (from the loader).
    """
    from fearl.errors import EnvError
    from fearl.spec.property import Spec

    if isinstance(spec, Spec):
        return spec
    path = Path(spec) if spec is not None else SPECS_DIR / default_file
    if not path.is_file():
        raise EnvError(f"safety spec {path} not found (pass spec=<path or Spec> to the env)")
    try:
        from fearl.spec import load_spec
    except ImportError as exc:
        raise EnvError(
            f"cannot load {path}: the spec loader fearl.spec.load_spec is not available ({exc}); "
            "pass an already lowered Spec as spec=..."
        ) from None
    return load_spec(path)


register_envs()
