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
            out["energy_closure"] = {"error_J": c["error"],
                                     "relative": c["relative"] if math.isfinite(c["relative"]) else None,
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
        rel = f"{c['relative']:.2e}" if c["relative"] is not None else "n/a"
        click.echo(f"               budget closure error {c['error_J']:.3g} J since {since}: "
                   f"{rel} of the {c['energy_scale_J']:.4g} J that flowed{approx}")
    if rebound:
        r = out.get("rebound")
        if r is None:
            click.echo("  rebound:     none (no contact, or still in contact at the end)")
        else:
            click.echo(f"  rebound:     impact at t = {r['impact_time']:.4f} s with {r['impact_speed']:.4f} m/s, "
                       f"left the support at t = {r['rebound_time']:.4f} s with {r['rebound_speed']:.4f} m/s")
            click.echo(f"               (v_out / v_in)^2 = {r['speed_ratio_squared']:.4f}; "
                       f"spin after impact {r['rebound_angular_speed']:.3f} rad/s")


def _progress(label: str, quiet: bool):
    """A progress callback writing 'label: k / n' on stderr (None when quiet)."""
    if quiet:
        return None
    state = {"last": 0.0}

    def show(k, n):
        import time as _t
        now = _t.perf_counter()
        if k == n or now - state["last"] > 0.5:
            state["last"] = now
            click.echo(f"\r{label}: {k} / {n}", err=True, nl=k == n)
    return show


@main.command()
@click.argument("runfile", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False),
              help="NetCDF file to write (default: RUNFILE's name with _metrics.nc; replaced if it exists).")
@click.option("--time", "at_time", type=float, default=None,
              help="Analyse the deposit at the snapshot nearest this time (s) instead of the final one.")
@click.option("--scenario", type=click.Path(dir_okay=False), default=None,
              help="Take the [analysis] table from this scenario file (the run's scenario with another "
                   "[analysis]; its simulation must be the same).")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Time series on every N-th snapshot (the last always included).")
@click.option("--no-series", is_flag=True, help="Deposit only, no time series.")
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON instead of a table.")
@click.option("--quiet", "-q", is_flag=True, help="No progress line.")
def analyse(runfile, output, at_time, scenario, every, no_series, as_json, quiet):
    """Deposit metrics, maps, outlines and time series of RUNFILE, to NetCDF (docs/analysis.md)."""
    from .analysis.analyse import AnalysisError, analyse_run
    from .analysis.maps import GridError
    from .analysis.netcdf import metrics_json, metrics_table, to_dataset, write_dataset
    from .scenario import ScenarioError
    out = Path(output) if output else Path(runfile).with_name(Path(runfile).stem + "_metrics.nc")
    if out.suffix.lower() in (".h5", ".hdf5") and out.resolve() == Path(runfile).resolve():
        _fail(f"{out}: expected a NetCDF output file other than the run file, found the run file itself")
    if out.parent and not out.parent.is_dir():
        _fail(f"{out}: expected an existing directory for the output, found no directory {out.parent}")
    try:
        a = analyse_run(runfile, time=at_time, scenario=scenario, series=not no_series, series_every=every,
                        progress=_progress("time series, snapshots", quiet))
    except ScenarioError as exc:
        _fail(str(exc))
    except (AnalysisError, GridError) as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{scenario or runfile}: cannot read ({exc.strerror or exc})")
    ds = to_dataset(a)
    try:
        write_dataset(ds, out)
    except OSError as exc:
        _fail(f"{out}: cannot write the NetCDF file ({exc})")
    if as_json:
        click.echo(metrics_json(ds, {"output": str(out)}))
    else:
        click.echo(metrics_table(ds))
        click.echo(f"-> {out}")


@main.command()
@click.argument("metrics", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-o", "--output", "outdir", type=click.Path(file_okay=False), required=True,
              help="Directory for the PNG figures (made if needed).")
def plot(metrics, outdir):
    """PNG figures of METRICS files written by `dembox analyse` (several: also comparisons)."""
    from .analysis.netcdf import open_metrics
    from .analysis.plots import case_figures, compare_figures
    datasets = {}
    for path in metrics:
        try:
            ds = open_metrics(path)
        except (OSError, ValueError) as exc:
            _fail(f"{path}: expected a NetCDF file written by dembox analyse, found an unreadable file ({exc})")
        if "R" not in ds or "L" not in ds:
            _fail(f"{path}: expected a NetCDF file written by dembox analyse, found no deposit metrics")
        stem = Path(path).stem
        if stem.endswith("_metrics"):
            stem = stem[: -len("_metrics")]
        while stem in datasets:
            stem += "_"
        datasets[stem] = ds
    written = []
    for stem, ds in datasets.items():
        written += case_figures(ds, outdir, stem)
    if len(datasets) > 1:
        written += compare_figures(datasets, outdir)
    for p in written:
        click.echo(str(p))


@main.command()
@click.argument("runfile", type=click.Path(dir_okay=False))
@click.option("--vtk", "vtk_dir", type=click.Path(file_okay=False), required=True,
              help="Directory for the .vtp files (one per snapshot) and the .pvd time series.")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Every N-th snapshot (the last always included).")
@click.option("--time", "times", type=float, multiple=True,
              help="Only the snapshot nearest this time (s); may be repeated.")
@click.option("--detail", type=click.Choice(["coarse", "fine"]), default="coarse", show_default=True,
              help="coarse: flat chamfers for the rounded edges (a brick: 24 points, 26 polygons); "
                   "fine: rounded edges and corners faceted.")
@click.option("--quiet", "-q", is_flag=True, help="No progress line.")
def export(runfile, vtk_dir, every, times, detail, quiet):
    """The bodies' surfaces per snapshot for ParaView (VTK XML PolyData + .pvd)."""
    import numpy as np

    from .analysis.frame import removal_stages
    from .analysis.series import stage_of_steps
    from .analysis.vtk import export_vtk
    from .scenario import ScenarioError, parse_scenario
    from .store import StoreError, read_run
    try:
        run = read_run(runfile)
    except (StoreError, OSError) as exc:
        _fail(f"{runfile}: {exc}")
    with run:
        if "snapshots" not in run.series_groups or run.rows("snapshots") == 0:
            _fail(f"{runfile}: expected a run file with snapshots, found none")
        t = np.asarray(run.series("snapshots", names=["time"])["time"], float)
        if times:
            rows = sorted({int(np.argmin(np.abs(t - x))) for x in times})
        else:
            rows = list(range(0, t.shape[0], every))
            if rows[-1] != t.shape[0] - 1:
                rows.append(t.shape[0] - 1)
        try:
            sc = parse_scenario(run.scenario_text, source=str(run.attrs.get("source", runfile)))
        except ScenarioError as exc:
            _fail(f"{runfile}: the scenario it holds: {exc}")
        removed = removal_stages(sc)
        names = [s.name for s in sc.supports]
        nstages = len(sc.run_stages())
        dt = run.attrs.get("dt")
        steps = np.rint(t[rows] / float(dt)).astype(np.int64) if dt else np.zeros(len(rows), np.int64)
        ends = (np.asarray(run.series("stages")["end_step"], np.int64)
                if "stages" in run.series_groups and run.rows("stages") else np.zeros(0, np.int64))
        stage_of_row = np.minimum(stage_of_steps(steps, ends), nstages - 1)
        sets = {int(k): [i for i, n in enumerate(names) if removed.get(n, nstages) > k]
                for k in sorted(set(int(x) for x in stage_of_row))}
        stem = Path(runfile).stem
        try:
            written = export_vtk(run, vtk_dir, stem, rows, stage_of_row, sets,
                                 progress=_progress("VTK, snapshots", quiet), detail=detail)
        except OSError as exc:
            _fail(f"{vtk_dir}: cannot write ({exc})")
    click.echo(f"{len(rows)} snapshots, {len(written)} files -> {Path(vtk_dir) / (stem + '.pvd')}")
