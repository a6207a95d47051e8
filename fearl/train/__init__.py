"""Training of Module S (behaviour cloning, certified CROWN-IBP training); needs the [train] extra.

Layer: on the side (uses fearl.envs, fearl.nn, fearl.spec, fearl.certify); never imported by the verifier.
Public modules (import them by name; nothing is imported eagerly)."""

__all__ = ["bc", "certified", "common", "dagger", "imitation", "losses", "model_card", "ppo", "sft", "spec_check",
           "teacher", "vla"]
