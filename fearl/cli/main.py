"""``fearl`` command line: a thin layer over the library.

Sub-commands live in their own modules (one concept each) and are registered
here.  Modules must only import light things (typer, rich, numpy) at top level;
torch/gymnasium are imported inside the commands that need them.
"""

from __future__ import annotations

import importlib

import typer

from fearl.cli.common import run_app, standard_app

app = typer.Typer(
    name="fearl",
    help="FEARL: verify Module S policies for every context z, certify safe regions, shield at run time.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


# (module, kind, name): kind "command" registers module.<name> function as a command,
# kind "group" adds module.app as a sub-command group named <name>.
_COMMANDS = [
    ("fearl.cli.verify_cmd", "command", "verify"),
    ("fearl.cli.instances_cmd", "command", "run-instance"),
    ("fearl.cli.instances_cmd", "command", "run-instances"),
    ("fearl.cli.certificate_cmd", "group", "certificate"),
    ("fearl.cli.plot_cmd", "command", "plot"),
    ("fearl.cli.regress_cmd", "command", "regress"),
    ("fearl.cli.envs_cmd", "group", "envs"),
    ("fearl.cli.train_cmd", "group", "train"),
    ("fearl.cli.eval_cmd", "command", "eval"),
]


def _register() -> None:
    for modname, kind, name in _COMMANDS:
        mod = importlib.import_module(modname)
        if kind == "group":
            app.add_typer(mod.app, name=name)
        else:
            app.command(name=name)(getattr(mod, name.replace("-", "_")))


_register()
standard_app(app, "fearl")


def main() -> None:
    from fearl.allocator import tune_malloc

    tune_malloc()  # numpy's large temporaries: no trim / re-fault cycle in a fresh process
    run_app(app)


if __name__ == "__main__":
    main()
