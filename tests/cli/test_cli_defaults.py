"""One home per default: every command's --k, --stride and --backend default to the library's value."""

from __future__ import annotations

import click

from vvn.cli import main
from vvn.features import BACKENDS, DEFAULT_BACKEND, DEFAULT_STRIDE
from vvn.network.edges import DEFAULT_K

LIBRARY = {"k": DEFAULT_K, "stride": DEFAULT_STRIDE, "backend": DEFAULT_BACKEND}


def _commands(group: click.Group, path=()):
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, path + (name,))
        else:
            yield path + (name,), cmd


def test_cli_defaults_are_the_library_defaults():
    seen = set()
    for path, cmd in _commands(main):
        for p in cmd.params:
            if isinstance(p, click.Option) and p.name in LIBRARY and p.default is not None:
                if p.name == "k" and "bench" in path:
                    continue  # benchmark sizes, not a network setting
                assert p.default == LIBRARY[p.name], f"vvn {' '.join(path)} {p.opts[0]} defaults to {p.default!r}"
                if p.name == "backend" and isinstance(p.type, click.Choice):
                    assert tuple(p.type.choices) == BACKENDS
                seen.add(p.name)
    assert seen == set(LIBRARY)
