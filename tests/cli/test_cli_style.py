"""One CLI style: every command's --help is walked and its shared flags checked (issue 10)."""

from __future__ import annotations

import re

import click
import pytest
from click.testing import CliRunner

from vvn.cli import _COMMAND_MODULES, main

#: Commands that write an output of their own: they refuse an existing one without --overwrite.
WRITERS = {
    "demo", "collection make procedural", "collection make cad", "collection make pascal", "collection make coco",
    "collection show",
    "cameras", "network build", "network learn-depth", "align", "reconstruct", "eval align", "eval recon", "eval dense",
}
#: Commands that only update a cache beside their input, or a benchmark's scratch folder.
NO_OUTPUT = {"collection info", "network info", "features", "bench align", "bench precompute"}


def _commands(group: click.Group, prefix: str = ""):
    for name, cmd in sorted(group.commands.items()):
        path = f"{prefix}{name}"
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, path + " ")
        else:
            yield path, cmd


COMMANDS = dict(_commands(main))


def _flags(cmd: click.Command) -> set[str]:
    return {o for p in cmd.params for o in getattr(p, "opts", []) + getattr(p, "secondary_opts", [])}


def test_every_command_module_is_registered():
    assert {c.split()[0] for c in COMMANDS} >= {"demo", "collection", "cameras", "features", "network", "align", "eval",
                                               "reconstruct", "bench"}
    assert len(_COMMAND_MODULES) == 9


def test_every_command_is_classified():
    assert set(COMMANDS) - WRITERS - NO_OUTPUT == set(), "new command: say whether it writes an output"


@pytest.mark.parametrize("path", sorted(COMMANDS))
def test_help_and_shared_flags(path):
    cmd = COMMANDS[path]
    r = CliRunner().invoke(main, path.split() + ["--help"])
    assert r.exit_code == 0, r.output
    assert r.output.startswith(f"Usage: vvn {path} ")
    flags = _flags(cmd)
    assert "--json" in flags, f"vvn {path}: no --json"
    if path in WRITERS:
        assert "--overwrite" in flags, f"vvn {path}: writes an output but has no --overwrite"
    # one name per concept: --backend (never --features), --mirror(s)/--no-mirror(s) pairs, -q/--quiet
    assert "--features" not in flags
    for f in flags:
        if f.startswith("--no-"):
            assert f"--{f[5:]}" in flags, f"vvn {path}: {f} without its --{f[5:]} twin"
    if "--quiet" in flags:
        assert "-q" in flags
    for p in cmd.params:  # choices come from the library, shown in the help
        if isinstance(p.type, click.Choice) and p.name in ("backend", "dock_rule", "pose", "solver"):
            assert type(p.type).__name__ == "LibraryChoice", (path, p.name)
            assert re.search(r"\[(\w+\|)+\w+\]", r.output), r.output


def test_backend_choices_are_the_librarys():
    from vvn.features.extract import BACKENDS

    backend = next(p for p in COMMANDS["network build"].params if p.name == "backend")
    assert tuple(backend.type.choices) == tuple(BACKENDS)


def test_text_by_default_json_on_request(tmp_path):
    from vvn.collection import save_collection
    from vvn.sources.procedural import make_procedural_collection

    save_collection(make_procedural_collection("car", 2, seed=0, progress=False), tmp_path / "C")
    r = CliRunner().invoke(main, ["collection", "info", str(tmp_path / "C")])
    assert r.exit_code == 0 and not r.output.lstrip().startswith("{")
    r = CliRunner().invoke(main, ["collection", "info", str(tmp_path / "C"), "--json"])
    import json

    assert json.loads(r.output)["instances"] == 2


def test_progress_is_line_based_off_a_terminal():
    import io

    from vvn.progress import bar

    buf = io.StringIO()
    with bar(total=3, desc="work", unit="obj", stream=buf) as b:
        for _ in range(3):
            b.update(1)
    assert buf.getvalue() == "work: 3/3 obj\n" and "\r" not in buf.getvalue()
    buf = io.StringIO()
    with bar(total=0, desc="nothing", stream=buf):
        pass
    assert buf.getvalue() == ""  # no stale 0-item bar
    buf = io.StringIO()
    assert list(bar(range(2), desc="it", stream=buf, progress=False)) == [0, 1] and buf.getvalue() == ""
