"""``vvn demo``: the whole pipeline on the embedded procedural default."""

from __future__ import annotations

import click

from .common import LearnedDepthType, backend_option, depth_camera_option, emit, json_option, overwrite_option, quiet_option

__all__ = ["register"]


@click.command("demo")
@click.option("--out", "out", type=click.Path(file_okay=False), default="vvn-demo", show_default=True)
@click.option("--class", "class_name", default="car", show_default=True, help="Procedural class.")
@click.option("--instances", type=click.IntRange(min=12), default=120, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@backend_option
@click.option("--learned-depth", type=LearnedDepthType(), default="auto", show_default=True,
              help="The packaged class prior's learned depth (procedural car; beyond the paper): 'auto' = each "
                   "object's points moved by a share chosen from the prior's error on the network's images; a "
                   "number = that fixed share; 0 = off.")
@depth_camera_option
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True)
@overwrite_option("--out (a previous demo output)")
@json_option
@quiet_option
def demo(out, class_name, instances, seed, backend, learned_depth, depth_camera, workers, overwrite, as_json,
         quiet) -> None:
    """Make a procedural collection, build its network, reconstruct held-out objects, score them."""
    from ..demo import DemoSettings, run_demo
    from ..reconstruct import ReconstructionSettings

    st = DemoSettings(class_name=class_name, instances=instances, seed=seed, backend=backend, workers=workers,
                      reconstruction=ReconstructionSettings(learned_depth=learned_depth, depth_camera=depth_camera))
    summary = run_demo(out, st, overwrite=overwrite, progress=not quiet, log=lambda m: click.echo(m, err=as_json))
    if as_json:
        emit(summary, as_json)


def register(group: click.Group) -> None:
    group.add_command(demo)
