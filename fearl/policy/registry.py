"""Load any saved Module C folder by the ``format`` recorded in its ``module_c.json``.

=========================  ==============================================
format                     class
=========================  ==============================================
``fearl-module-c/1``       :class:`fearl.policy.module_c.ModuleC`
``fearl-structured-c/1``   :class:`fearl.policy.structured.StructuredModuleC`
``fearl-vla-c/1``          :class:`fearl.policy.vla.VLAModuleC`
=========================  ==============================================
"""

from __future__ import annotations

import json
from pathlib import Path

from fearl.errors import ConfigError


def load_module_c(folder: str | Path):
    """The Module C saved in ``folder`` (eval mode), whichever kind it is.

    Raises:
        ConfigError: not a Module C folder, or an unknown format.
    """
    src = Path(folder)
    meta_file = src / "module_c.json"
    if not meta_file.is_file():
        raise ConfigError(f"{src} is not a Module C folder (needs module_c.json)")
    fmt = json.loads(meta_file.read_text()).get("format", "fearl-module-c/1")
    if fmt == "fearl-module-c/1":
        from fearl.policy.module_c import ModuleC

        return ModuleC.load(src)
    if fmt == "fearl-structured-c/1":
        from fearl.policy.structured import StructuredModuleC

        return StructuredModuleC.load(src)
    if fmt == "fearl-vla-c/1":
        from fearl.policy.vla import VLAModuleC

        return VLAModuleC.load(src)
    raise ConfigError(f"{meta_file}: unknown Module C format {fmt!r}")
