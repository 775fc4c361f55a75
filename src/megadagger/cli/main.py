"""``megadagger`` entry point. Each command group lives in its own module with a ``register(app)``."""

from __future__ import annotations

import importlib

import typer

from megadagger import numerics
from megadagger.cli.common import install_error_handler

app = typer.Typer(
    name="megadagger",
    help=(
        "MEGA-DAgger: interactive imitation learning from multiple imperfect experts, "
        "with a fast F1TENTH-compatible simulator.\n\n"
        "Start with `megadagger reproduce --profile quick --out results/quick`."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _print_version(value: bool) -> None:
    if value:
        import megadagger

        typer.echo(f"megadagger {megadagger.__version__}")
        raise typer.Exit()


# Command modules, in the order their commands appear in --help.
COMMAND_MODULES = ("reproduce", "train", "drive", "evaluate", "tracks", "deploy", "datasets")


@app.callback()
def _global_options(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="Print the installed version and exit."),
    numerics_mode: str = typer.Option(
        "fast", "--numerics", envvar=numerics.ENV_VAR, metavar="fast|portable",
        help="'portable': MKL, oneDNN, PyTorch and NumPy code paths that give the same numbers "
             "on Intel and AMD CPUs (slower; see docs/reliability.md). 'fast' (default): the "
             "fastest paths of this CPU."),
) -> None:
    """MEGA-DAgger: interactive imitation learning from multiple imperfect experts."""
    try:
        late = numerics.apply(numerics_mode)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--numerics") from None
    if late:  # NumPy/PyTorch are loaded already: the libraries read the variables only at start
        numerics.reexec()


def _register_all() -> None:
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"megadagger.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"megadagger.cli.{name}":
                continue  # command group not part of this build
            raise
        module.register(app)


_register_all()
install_error_handler(app)  # user errors: one line, no traceback (megadagger.cli.common)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
