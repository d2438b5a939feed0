"""One home per default: every command's --k, --backend, --test-fraction and --workers default to the
library's value (the CLI modules stay light, so they repeat the literal; this test keeps them equal), and
every --stride defaults to None, the collection's own (vvn.features.default_stride)."""

from __future__ import annotations

import click

from vvn.cli import main
from vvn.features import BACKENDS, DEFAULT_BACKEND
from vvn.evaluate.protocol import DEFAULT_TEST_FRACTION
from vvn.network.edges import DEFAULT_K
from vvn.parallel import DEFAULT_WORKERS

LIBRARY = {"k": DEFAULT_K, "stride": None, "backend": DEFAULT_BACKEND,
           "test_fraction": DEFAULT_TEST_FRACTION, "workers": DEFAULT_WORKERS}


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
            if isinstance(p, click.Option) and p.name in LIBRARY and (p.default is not None or p.name == "stride"):
                if p.name == "k" and "bench" in path:
                    continue  # benchmark sizes, not a network setting
                if p.name == "workers" and path[0] in ("features", "network"):
                    continue  # extraction and build default to one process, as build_network does
                assert p.default == LIBRARY[p.name], f"vvn {' '.join(path)} {p.opts[0]} defaults to {p.default!r}"
                if p.name == "backend" and isinstance(p.type, click.Choice):
                    assert tuple(p.type.choices) == BACKENDS
                seen.add(p.name)
    assert seen == set(LIBRARY)
