"""LoRA on the backbones' attention projections through ``peft``.

Target module names differ by architecture: BERT keeps ``query/key/value``
(+ the output ``dense``, which is not only attention and is left out), the
transformers-5 ViT names them ``q_proj/k_proj/v_proj/o_proj``.  They are read
from the model, not assumed: :func:`attention_targets` lists what is there.
"""

from __future__ import annotations

from torch import nn

from fearl.errors import ConfigError

_ATTENTION_LEAVES = ("query", "key", "value", "q_proj", "k_proj", "v_proj", "o_proj")


def attention_targets(model: nn.Module) -> list[str]:
    """The distinct leaf names of ``model``'s attention projections (``nn.Linear`` only)."""
    found = {name.rsplit(".", 1)[-1] for name, m in model.named_modules()
             if isinstance(m, nn.Linear) and name.rsplit(".", 1)[-1] in _ATTENTION_LEAVES}
    return sorted(found)


def add_lora(model: nn.Module, *, r: int = 8, alpha: int = 16, dropout: float = 0.05) -> int:
    """Inject LoRA adapters into ``model`` in place and freeze its other weights.

    Returns:
        the number of trainable (LoRA) parameters added.

    Raises:
        ConfigError: no attention projections found.
    """
    from peft import LoraConfig, inject_adapter_in_model

    targets = attention_targets(model)
    if not targets:
        raise ConfigError(f"{type(model).__name__} has no attention projections named {_ATTENTION_LEAVES}")
    for p in model.parameters():
        p.requires_grad_(False)
    inject_adapter_in_model(LoraConfig(r=r, lora_alpha=alpha, lora_dropout=dropout, target_modules=targets), model)
    n = 0
    for name, p in model.named_parameters():
        if "lora_" in name:
            p.requires_grad_(True)
            n += p.numel()
    return n


def merge_lora(model: nn.Module) -> None:
    """Fold LoRA deltas into the base weights (``W <- W + scale B A``) and drop the adapters."""
    from peft.tuners.lora import LoraLayer

    for name, m in list(model.named_modules()):
        if isinstance(m, LoraLayer):
            m.merge()
            parent = model.get_submodule(name.rsplit(".", 1)[0]) if "." in name else model
            setattr(parent, name.rsplit(".", 1)[-1], m.get_base_layer())
