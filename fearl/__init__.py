"""FEARL: Foundation-Enabled Assured Robot Learning.

Formal verification of Module S (a small ReLU MLP on ``[s; z]``) for **every**
context ``z`` in ``[-1, 1]^dc``.  ``import fearl`` stays light: no torch, no
gymnasium; heavy parts are imported on use.

Public API (lazily imported)::

    fearl.load_spec(path)        -> fearl.spec.property.Spec
    fearl.load_network(path)     -> fearl.nn.Network
    fearl.verify(model, spec, backend="exact", ...)    -> fearl.api.VerificationReport
    fearl.certify.certify(model, spec, backend="eprove", ...) -> fearl.certify.certificate.Certificate
"""

from __future__ import annotations

from fearl.errors import FearlError

__version__ = "0.1.0"
__all__ = ["FearlError", "load_spec", "load_network", "verify", "certify", "__version__"]


def load_spec(path, **kwargs):
    """Parse, lower and validate a ``.spec`` or ``.vnnlib`` file (see :mod:`fearl.spec`)."""
    from fearl.spec import load_spec as _load

    return _load(path, **kwargs)


def load_network(path, **kwargs):
    """Load a network (``.onnx``, ``.onnx.gz`` or FEARL ``.npz``; see docs/formats.md) as a :class:`fearl.nn.Network`.

    ONNX files are checked against onnxruntime (keyword arguments go to
    :func:`fearl.nn.onnx_io.load_onnx`).
    """
    from fearl.nn.onnx_io import load_network as _load

    return _load(path, **kwargs)


def verify(model, spec, backend: str = "exact", **kwargs):
    """Verify every property of ``spec`` on ``model``: a :class:`~fearl.api.VerificationReport` (see :mod:`fearl.api`)."""
    from fearl.api import verify as _verify

    return _verify(model, spec, backend=backend, **kwargs)



def __getattr__(name: str):
    # ``fearl.certify`` is the certification package (its entry point: ``fearl.certify.certify``),
    # imported on first use so ``import fearl`` stays light
    if name == "certify":
        import importlib

        return importlib.import_module("fearl.certify")
    raise AttributeError(f"module 'fearl' has no attribute {name!r}")
