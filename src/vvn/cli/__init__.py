"""The ``vvn`` command line: thin wrappers that parse arguments, call one stage, and print.

Every subcommand lives in a module of this package that defines ``register(group)``; all of them
are imported (a missing one is an error, never skipped). The shared options and the output style
are in :mod:`vvn.cli.common`.

Errors: a user error (:class:`vvn.errors.VvnError`, an OS error such as a read-only folder or a
full disk, or a bad command line) is printed as the one line ``vvn: error: ...`` naming the
culprit, with exit code 2 and no traceback. ``vvn --debug ...`` (or ``VVN_DEBUG=1``) shows the
traceback of any error instead. An unexpected exception (a bug) is one line too, with exit code 1.
"""

from __future__ import annotations

import importlib
import io
import os
import sys

import click

from ..errors import VvnError
from ..io import user_error

__all__ = ["main"]

#: Subcommand modules, in help order. Each defines ``register(group: click.Group) -> None``.
_COMMAND_MODULES = ("demo", "collection", "cameras", "features", "network", "align", "evaluate", "reconstruct", "bench")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _fail(message: str, code: int) -> None:
    click.echo(f"vvn: error: {_one_line(message)}", err=True)
    sys.exit(code)


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush does not fail again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        pass  # no real file descriptor (an in-process runner): nothing to flush there


class _Group(click.Group):
    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """Run the CLI; usage errors become one line (click would print its usage block)."""
        try:
            rv = super().main(args, "vvn", complete_var, standalone_mode=False, **extra)
        except click.UsageError as exc:
            cmd = exc.ctx.command_path if exc.ctx is not None else "vvn"
            _fail(f"{exc.format_message()} (see `{cmd} --help`)", 2)
        except click.ClickException as exc:
            _fail(exc.format_message(), exc.exit_code)
        except click.exceptions.Abort:
            click.echo("vvn: interrupted", err=True)
            sys.exit(130)
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (click.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except Exception as exc:
            if ctx.meta.get("vvn_debug") or os.environ.get("VVN_DEBUG", "") not in ("", "0"):
                raise
            if isinstance(exc, VvnError):
                _fail(str(exc), 2)
            if isinstance(exc, BrokenPipeError):  # the reader went away (`vvn ... | head`): stop quietly
                _silence_stdout()
                sys.exit(141)  # 128 + SIGPIPE, as a shell reports a process its pipe ended
            if isinstance(exc, OSError):  # permission, read-only, disk full... not caught nearer
                _fail(str(user_error(exc)), 2)
            _fail(f"internal error: {type(exc).__name__}: {exc} (rerun with `vvn --debug` for the traceback)", 1)
        except KeyboardInterrupt:
            click.echo("vvn: interrupted", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="vvn")
@click.option("--debug", is_flag=True, help="Show the full traceback of any error.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """Virtual View Networks: single-image 3D object reconstruction from a class collection."""
    ctx.meta["vvn_debug"] = debug


for _name in _COMMAND_MODULES:
    importlib.import_module(f"{__name__}.{_name}").register(main)
