"""The `dembox` command: click commands only, no physics."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from . import __version__

EXIT_INPUT = 2
#: bodies of each fill listed by `dembox check` (without --all-bodies)
_FILL_BODIES_SHOWN = 3


def _fail(message: str, code: int = EXIT_INPUT):
    click.echo(f"error: {message}", err=True)
    sys.exit(code)


def _load(path: str):
    from .scenario import ScenarioError, load_scenario
    try:
        return load_scenario(path)
    except ScenarioError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{path}: cannot read the scenario ({exc.strerror or exc})")


def _model(scenario, allow_unstable_dt=None):
    from .model import TimeStepError, build_model
    from .shapes import ShapeError
    try:
        return build_model(scenario, allow_unstable_dt=allow_unstable_dt)
    except TimeStepError as exc:
        _fail(str(exc))
    except ShapeError as exc:
        _fail(f"{exc.where or 'shapes'}: {exc}")
    except ValueError as exc:
        _fail(str(exc))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="dembox")
def main():
    """dembox: discrete element simulation of rock avalanches (spheropolyhedra)."""


@main.command()
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="Run file (HDF5); default: [output] file.")
@click.option("--resume", is_flag=True, help="Continue the run file from its last checkpoint.")
@click.option("--overwrite", is_flag=True, help="Replace an existing run file.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="Numba threads (default: all cores).")
@click.option("--quiet", "-q", is_flag=True, help="No progress line.")
@click.option("--allow-unstable-dt", is_flag=True, default=None,
              help="Run even if dt exceeds the estimated critical time step.")
def run(scenario, output, resume, overwrite, threads, quiet, allow_unstable_dt):
    """Run SCENARIO (TOML) and write the run file."""
    if resume and overwrite:
        _fail("--resume and --overwrite exclude each other")
    sc = _load(scenario)
    model = _model(sc, allow_unstable_dt)
    if threads is not None:
        import numba
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    from .run import RunError, run_scenario
    out = Path(output) if output else Path(sc.output.file)
    if not quiet:
        ts = model.time_step
        click.echo(f"dembox {__version__}: {sc.title!r}: {model.nfree} free bodies, "
                   f"{model.nbody - model.nfree} supports, dt = {ts.dt:.3e} s "
                   f"({'auto, ' if ts.auto else ''}critical {ts.critical:.3e} s), "
                   f"{'resuming ' if resume else ''}-> {out}", err=True)
    try:
        result = run_scenario(sc, out, resume=resume, overwrite=overwrite, quiet=quiet,
                              allow_unstable_dt=allow_unstable_dt, model=model)
    except RunError as exc:
        _fail(str(exc), exc.exit_code)
    if result.status == "interrupted":
        click.echo(result.message, err=True)
        sys.exit(130)
    if not quiet:
        click.echo(f"done: {result.steps} steps, t = {result.time:.6g} s, wall {result.wall:.1f} s -> {out}",
                   err=True)


@main.command()
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("--all-bodies", is_flag=True, help="List every body of every fill (default: the first few).")
def check(scenario, all_bodies):
    """Validate SCENARIO and print what it would run."""
    sc = _load(scenario)
    model = _model(sc, allow_unstable_dt=True)
    from .stages import plan_stages
    try:
        plan_stages(sc, model, allow_unstable_dt=True)     # dt "auto" follows the stiffest stage
    except ValueError as exc:
        _fail(str(exc))
    geo = model.geometry
    ts = model.time_step
    click.echo(f"scenario: {sc.source}  (format {sc.format}, sha256 {sc.canonical_hash[:12]})")
    click.echo(f"title:    {sc.title}")
    click.echo(f"bodies:   {model.nfree} free, {model.nbody - model.nfree} supports")
    shown_per_fill = {}
    for b in range(model.nbody):
        name = model.body_names[b] or f"bodies[{b}]"
        mat = model.material_names[geo.material[b]]
        s = model.shapes[model.body_shape[b]]
        if b < model.nfree:
            fill = sc.bodies[b].fill
            if fill is not None and not all_bodies:
                k = shown_per_fill.get(fill, 0)
                shown_per_fill[fill] = k + 1
                f = sc.fills[fill]
                if k == _FILL_BODIES_SHOWN and f.count > _FILL_BODIES_SHOWN:
                    click.echo(f"  ... and {f.count - _FILL_BODIES_SHOWN} more bodies of fill '{f.name}' "
                               f"(same shape and material; --all-bodies lists them)")
                if k >= _FILL_BODIES_SHOWN:
                    continue
            inertia = ", ".join(f"{x:.4g}" for x in geo.inertia[b])
            click.echo(f"  [{b}] {name}: shape {model.body_shape[b]} ({s.kind}, {s.nv} vertices, {s.ne} edges, "
                       f"{s.nf} faces, r = {s.radius:g} m), {mat}, mass {geo.mass[b]:.6g} kg, "
                       f"principal inertia [{inertia}] kg m2")
        else:
            click.echo(f"  [{b}] support {name}: {s.kind}, {mat}, r = {s.radius:g} m (fixed)")
    if sc.fills:
        from .fills import fill_report
        for line in fill_report(sc):
            click.echo(line)
    click.echo("contact pairs:")
    for a, b in sc.used_pairs():
        it = sc.interaction(a, b)
        click.echo(f"  {a} / {b}: kn = {it.kn:g} N/m, en2 = {it.en2:g}, kt/kn = {it.kt_kn:g}, mu = {it.mu:g}")
    if sc.stages:
        from .stages import stage_report
        for line in stage_report(sc):
            click.echo(line)
    click.echo(f"critical time step: {ts.critical:.4e} s ({ts.detail})")
    verdict = "" if ts.auto or ts.dt <= ts.critical else "  ** ABOVE the critical step: refused unless --allow-unstable-dt"
    click.echo(f"time step used:     {ts.dt:.4e} s ({'auto: ' + str(ts.safety) + ' x critical' if ts.auto else 'given'}){verdict}")
    steps = math.ceil(sc.simulation.duration / ts.dt - 1e-9)
    longest = "at most " if sc.stages else ""
    click.echo(f"duration: {longest}{sc.simulation.duration:g} s = {longest}{steps} steps; snapshots every "
               f"{sc.output.snapshot_every:g} s, checkpoints every {sc.output.checkpoint_every:g} s -> {sc.output.file}")


@main.command()
@click.argument("runfile", type=click.Path(dir_okay=False))
@click.option("--rebound", is_flag=True, help="Also summarise the first rebound of body 0.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def info(runfile, rebound, as_json):
    """Summarise a run file (also one left by an interrupted or killed run)."""
    from .store import StoreError, read_run
    try:
        run = read_run(runfile)
    except (StoreError, OSError) as exc:
        _fail(f"{runfile}: {exc}")
    with run:
        out = {"file": str(runfile), "title": run.title, "status": run.status,
               "dembox_version": run.dembox_version, "created": run.created, "updated": run.updated}
        total = run.attrs.get("total_steps")
        dt = run.attrs.get("dt")
        ck = run.checkpoint_attrs
        out["checkpoint_step"] = int(ck.get("step", 0)) if run.has_checkpoint else None
        out["checkpoint_time"] = float(ck.get("time", 0.0)) if run.has_checkpoint else None
        out["total_steps"] = int(total) if total is not None else None
        out["dt"] = float(dt) if dt is not None else None
        out["snapshots"] = run.rows("snapshots") if "snapshots" in run.series_groups else 0
        if "failure" in run.attrs:
            out["failure"] = run.attrs["failure"]
        if "energy" in run.series_groups and run.rows("energy"):
            e = run.series("energy", rows=slice(-1, None))
            e0 = run.series("energy", rows=slice(0, 1))
            out["energy_initial_J"] = float(e0["total"][0])
            out["energy_final"] = {k: float(v[0]) for k, v in e.items() if k != "time"}
            from .analysis.energy import final_closure
            c = final_closure(run)
            out["energy_closure"] = {"error_J": c["error"], "relative": c["relative"],
                                     "reference_total_J": c["reference_total"],
                                     "reference_time_s": c["reference_time"], "energy_scale_J": c["energy_scale"],
                                     "segments": c["segments"], "source": c["source"]}
        if rebound:
            from .analysis.impact import first_rebound
            out["rebound"] = first_rebound(run)
    if as_json:
        click.echo(json.dumps(out, indent=2))
        return
    click.echo(f"{out['file']}: {out['title']!r}")
    state = out["status"]
    if state == "running":
        state += " (or stopped without warning: resume with --resume)"
    click.echo(f"  status:      {state}")
    if "failure" in out:
        click.echo(f"  failure:     {out['failure']}")
    if out["checkpoint_step"] is not None and out["total_steps"]:
        pct = 100.0 * out["checkpoint_step"] / out["total_steps"]
        click.echo(f"  checkpoint:  step {out['checkpoint_step']} of {out['total_steps']} "
                   f"(t = {out['checkpoint_time']:.6g} s, {pct:.1f} %), dt = {out['dt']:.4g} s")
    click.echo(f"  snapshots:   {out['snapshots']}")
    if "energy_final" in out:
        ef = out["energy_final"]
        e0 = out["energy_initial_J"]
        c = out["energy_closure"]
        click.echo(f"  energy (J):  initial {e0:.6g}; now kinetic {ef['kinetic_translational'] + ef['kinetic_rotational']:.4g}, "
                   f"potential {ef['potential']:.6g}")
        diss = {k: v for k, v in ef.items() if k.startswith("dissipated")}
        click.echo("               dissipated: " + ", ".join(f"{k[11:]} {v:.4g}" for k, v in diss.items()))
        since = ("t = 0" if c["segments"] <= 1 else
                 f"the reference at t = {c['reference_time_s']:.6g} s (the last stage start that changed "
                 f"gravity or the contact law)")
        approx = "" if c["source"] in ("energy_reference", "first row") else f" [older run file: {c['source']}]"
        click.echo(f"               budget closure error {c['error_J']:.3g} J since {since}: "
                   f"{c['relative']:.2e} of the {c['energy_scale_J']:.4g} J that flowed{approx}")
    if rebound:
        r = out.get("rebound")
        if r is None:
            click.echo("  rebound:     none (no contact, or still in contact at the end)")
        else:
            click.echo(f"  rebound:     impact at t = {r['impact_time']:.4f} s with {r['impact_speed']:.4f} m/s, "
                       f"left the support at t = {r['rebound_time']:.4f} s with {r['rebound_speed']:.4f} m/s")
            click.echo(f"               (v_out / v_in)^2 = {r['speed_ratio_squared']:.4f}; "
                       f"spin after impact {r['rebound_angular_speed']:.3f} rad/s")
