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
    from .scenario import ScenarioError
    from .shapes import ShapeError
    try:
        return build_model(scenario, allow_unstable_dt=allow_unstable_dt)
    except (TimeStepError, ScenarioError) as exc:      # ScenarioError: a fill that cannot be placed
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
    click.echo(f"scenario: {sc.source}  (format {sc.format}, sha256 {sc.canonical_hash[:12]})")
    click.echo(f"title:    {sc.title}")
    if sc.terrain_supports:                             # before the model: what the files hold
        from .terrain.report import terrain_report
        for line in terrain_report(sc):
            click.echo(line)
    model = _model(sc, allow_unstable_dt=True)          # dt "auto" follows the stiffest stage
    geo = model.geometry
    ts = model.time_step
    click.echo(f"bodies:   {model.nfree} free, {model.nbody - model.nfree} supports")
    shown_per_fill = {}
    for b in range(model.nbody):
        name = model.body_names[b] or f"bodies[{b}]"
        mat = model.material_names[geo.material[b]]
        s = model.shapes[model.body_shape[b]]
        if b < model.nfree:
            fill = model.bodies[b].fill
            if fill is not None and not all_bodies:
                k = shown_per_fill.get(fill, 0)
                shown_per_fill[fill] = k + 1
                f = sc.fills[fill]
                if k == _FILL_BODIES_SHOWN and f.count > _FILL_BODIES_SHOWN:
                    click.echo(f"  ... and {f.count - _FILL_BODIES_SHOWN} more bodies of fill '{f.name}' "
                               f"(same material{'' if len(f.shape_names) == 1 and f.sizes is None and f.type != 'jointed' else ', shapes of their own'}; --all-bodies lists them)")
                if k >= _FILL_BODIES_SHOWN:
                    continue
            inertia = ", ".join(f"{x:.4g}" for x in geo.inertia[b])
            click.echo(f"  [{b}] {name}: shape {model.body_shape[b]} ({s.kind}, {s.nv} vertices, {s.ne} edges, "
                       f"{s.nf} faces, r = {s.radius:g} m), {mat}, mass {geo.mass[b]:.6g} kg, "
                       f"principal inertia [{inertia}] kg m2")
        else:
            click.echo(f"  [{b}] support {name}: {s.kind}, {mat}, r = {s.radius:g} m (fixed)")
    from .blocks.report import shape_report
    for line in shape_report(sc, model):
        click.echo(line)
    if sc.fills:
        from .fills import fill_report
        for line in fill_report(sc, model.fills, model.shapes):
            click.echo(line)
    click.echo("contact pairs:")
    for a, b in sc.used_pairs():
        it = sc.interaction(a, b)
        if not it.collide:
            click.echo(f"  {a} / {b}: do not collide (collide = false)")
            continue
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
    from .overlaps import SHALLOW_REPORT, TOUCH_RATIO, intersection_message, shallow_message
    from .run import start_overlaps
    rep = start_overlaps(sc, model)
    if rep.intersecting:
        _fail(intersection_message(model, rep))
    if rep.shallow_max_ratio > SHALLOW_REPORT:
        click.echo("initial overlaps: " + shallow_message(model, rep).removeprefix("warning: "))
    elif rep.shallow_count:
        click.echo(f"initial overlaps: {rep.shallow_count} contact point(s), the largest {rep.shallow_max:.3g} m "
                   f"({100 * rep.shallow_max_ratio:.2g} % of r_i + r_j)")
    else:
        touch = (f" ({rep.touching_count} contact point(s) touch: overlap at most "
                 f"{TOUCH_RATIO:g} of r_i + r_j)" if rep.touching_count else "")
        click.echo("initial overlaps: none" + touch)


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
               "dembox_version": run.dembox_version, "created": run.created, "updated": run.updated,
               "physics_version": (int(run.attrs["physics_version"]) if "physics_version" in run.attrs
                                   else None)}
        total = run.attrs.get("total_steps")
        dt = run.attrs.get("dt")
        ck = run.checkpoint_attrs
        out["checkpoint_step"] = int(ck.get("step", 0)) if run.has_checkpoint else None
        out["checkpoint_time"] = float(ck.get("time", 0.0)) if run.has_checkpoint else None
        out["total_steps"] = int(total) if total is not None else None
        out["dt"] = float(dt) if dt is not None else None
        out["snapshots"] = run.rows("snapshots") if "snapshots" in run.series_groups else 0
        out["wall_time_s"] = float(run.attrs["wall_time"]) if "wall_time" in run.attrs else None
        if "failure" in run.attrs:
            out["failure"] = run.attrs["failure"]
        if "bodies_left_domain" in run.attrs:
            names = str(run.attrs.get("bodies_left_domain_names", ""))
            out["bodies_left_domain"] = int(run.attrs["bodies_left_domain"])
            out["bodies_left_domain_names"] = names.split("\n") if names else []
        if "initial_overlap_count" in run.attrs:
            out["initial_overlaps"] = {"count": int(run.attrs["initial_overlap_count"]),
                                       "max_m": float(run.attrs["initial_overlap_max"]),
                                       "energy_J": float(run.attrs["initial_overlap_energy"])}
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
            try:
                out["rebound"] = first_rebound(run)
            except ValueError as e:
                _fail(f"{runfile}: {e}")
    if as_json:
        click.echo(json.dumps(out, indent=2))
        return
    click.echo(f"{out['file']}: {out['title']!r}")
    state = out["status"]
    if state == "running":
        state += " (or stopped without warning: resume with --resume)"
    click.echo(f"  status:      {state}")
    physics = out["physics_version"]
    click.echo(f"  written by:  dembox {out['dembox_version'] or '?'}, physics version "
               f"{physics if physics is not None else '? (not recorded)'}")
    if "failure" in out:
        click.echo(f"  failure:     {out['failure']}")
    if out["checkpoint_step"] is not None and out["total_steps"]:
        pct = 100.0 * out["checkpoint_step"] / out["total_steps"]
        click.echo(f"  checkpoint:  step {out['checkpoint_step']} of {out['total_steps']} "
                   f"(t = {out['checkpoint_time']:.6g} s, {pct:.1f} %), dt = {out['dt']:.4g} s")
    click.echo(f"  snapshots:   {out['snapshots']}")
    if out["wall_time_s"] is not None:
        w = out["wall_time_s"]
        click.echo(f"  wall time:   {w:.1f} s ({int(w // 3600)} h {int(w % 3600 // 60):02d} min) of computation "
                   f"up to the checkpoint, all sessions")
    if "initial_overlaps" in out:
        o = out["initial_overlaps"]
        click.echo(f"  overlaps:    {o['count']} contact point(s) overlapping at the start, the largest by "
                   f"{o['max_m']:.3g} m, {o['energy_J']:.3g} J of elastic energy")
    if "bodies_left_domain" in out:
        names = [n for n in out["bodies_left_domain_names"] if n]
        shown = (": " + ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")) if names else ""
        click.echo(f"  left domain: {out['bodies_left_domain']} free bodies, in free flight from then on{shown}")
    if "energy_final" in out:
        ef = out["energy_final"]
        e0 = out["energy_initial_J"]
        c = out["energy_closure"]
        click.echo(f"  energy (J):  initial {e0:.6g}; now kinetic {ef['kinetic_translational'] + ef['kinetic_rotational']:.4g}, "
                   f"potential {ef['potential']:.6g}")
        diss = {k: v for k, v in ef.items() if k.startswith("dissipated")}
        click.echo("               dissipated: " + ", ".join(f"{k[11:]} {v:.4g}" for k, v in diss.items()))
        if "added_handover_body_body" in ef:
            click.echo(f"               added at contact hand-overs (net): body_body {ef['added_handover_body_body']:.4g}, "
                       f"body_support {ef['added_handover_body_support']:.4g}")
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
@click.option("--raster", type=click.Choice(["both", "tif", "asc", "none"]), default="both", show_default=True,
              help="On a terrain: the thickness map as a raster in the terrain's georeference, beside the "
                   "NetCDF file: <stem>_thickness.tif (GeoTIFF) and/or <stem>_thickness.asc (ESRI ASCII).")
@click.option("--quiet", "-q", is_flag=True, help="No progress line.")
def analyse(runfile, output, at_time, scenario, every, no_series, as_json, raster, quiet):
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
    rasters = []
    terrain = a.deposit.get("terrain")
    if terrain is not None and raster != "none":
        from .analysis.terrain import write_thickness_rasters
        stem = out.stem[: -len("_metrics")] if out.stem.endswith("_metrics") else out.stem
        formats = ("tif", "asc") if raster == "both" else (raster,)
        try:
            rasters = write_thickness_rasters(terrain["map"], out.with_name(stem + "_thickness"), formats,
                                              elevation=terrain["elevation"])
        except (OSError, ValueError) as exc:
            _fail(f"{out.with_name(stem + '_thickness')}: cannot write the thickness raster ({exc})")
    if as_json:
        click.echo(metrics_json(ds, {"output": str(out), "rasters": [str(p) for p in rasters]}))
    else:
        click.echo(metrics_table(ds))
        click.echo(f"-> {out}")
        for p in rasters:
            click.echo(f"-> {p}")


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
@click.option("--vtk", "vtk_dir", type=click.Path(file_okay=False), default=None,
              help="Directory for the .vtp files (one per snapshot) and the .pvd time series.")
@click.option("--shp", "shp_path", type=click.Path(dir_okay=False), default=None,
              help="Rockable scene: the shape library PATH.shp of the bodies and supports, and the conf-file "
                   "PATH.conf placing them as in the last snapshot (or the one --time names).")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Every N-th snapshot (the last always included).")
@click.option("--time", "times", type=float, multiple=True,
              help="Only the snapshot nearest this time (s); may be repeated.")
@click.option("--detail", type=click.Choice(["coarse", "fine"]), default="coarse", show_default=True,
              help="coarse: flat chamfers for the rounded edges (a brick: 24 points, 26 polygons); "
                   "fine: rounded edges and corners faceted.")
@click.option("--quiet", "-q", is_flag=True, help="No progress line.")
def export(runfile, vtk_dir, shp_path, every, times, detail, quiet):
    """The bodies' surfaces per snapshot for ParaView (VTK XML PolyData + .pvd), and/or the
    scene as a Rockable shape library and conf-file."""
    import numpy as np

    from .analysis.frame import removal_stages
    from .analysis.series import stage_of_steps
    from .analysis.vtk import export_vtk
    from .analysis.terrain import parse_stored_scenario
    from .scenario import ScenarioError
    from .store import StoreError, read_run
    if vtk_dir is None and shp_path is None:
        _fail("dembox export: expected --vtk DIR and/or --shp PATH, found neither")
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
            sc = parse_stored_scenario(run.scenario_text, str(run.attrs.get("source", runfile)))
        except ScenarioError as exc:
            _fail(f"{runfile}: the scenario it holds: {exc}")
        removed = removal_stages(sc)
        stages = sc.run_stages()
        nstages = len(stages)
        dt = run.attrs.get("dt")
        steps = np.rint(t[rows] / float(dt)).astype(np.int64) if dt else np.zeros(len(rows), np.int64)
        ends = (np.asarray(run.series("stages")["end_step"], np.int64)
                if "stages" in run.series_groups and run.rows("stages") else np.zeros(0, np.int64))
        stage_of_row = np.minimum(stage_of_steps(steps, ends), nstages - 1)
        if shp_path is not None:
            from .analysis.rockable import export_rockable
            k_stage = int(stage_of_row[-1])
            gone = {n for n, k in removed.items() if k <= k_stage}
            try:
                written_shp, conf, notes = export_rockable(run, shp_path, rows[-1], gravity=stages[k_stage].gravity,
                                                           absent=gone)
            except OSError as exc:
                _fail(f"{shp_path}: cannot write ({exc})")
            for note in notes:
                click.echo(f"note: {note}", err=True)
            click.echo(f"Rockable: {written_shp} and {conf} (t = {t[rows[-1]]:.6g} s)")
        if vtk_dir is None:
            return
        # the supports stored as bodies (/model/supports) by index; terrains go to their own files
        stored = run.model["supports"]["name"]
        stored = str(stored).split("\n") if str(stored) else []
        tnames = set(run.terrain_names)
        names = list(stored)
        sets = {int(k): [i for i, n in enumerate(names) if removed.get(n, nstages) > k and n not in tnames]
                for k in sorted(set(int(x) for x in stage_of_row))}
        terrain_stages = {n: removed.get(n, nstages) for n in run.terrain_names}
        stem = Path(runfile).stem
        try:
            written = export_vtk(run, vtk_dir, stem, rows, stage_of_row, sets,
                                 progress=_progress("VTK, snapshots", quiet), detail=detail,
                                 terrain_until=terrain_stages)
        except OSError as exc:
            _fail(f"{vtk_dir}: cannot write ({exc})")
    click.echo(f"{len(rows)} snapshots, {len(written)} files -> {Path(vtk_dir) / (stem + '.pvd')}")


# --------------------------------------------------------------------------- calibration and studies
def _input_error(exc):
    """InputError / ScenarioError -> 'error: key: expected ..., found ...', exit 2."""
    _fail(str(exc))


def _study_progress(quiet: bool):
    """'label: k / n' on stderr, updated in place on a terminal (nothing when quiet or not a terminal)."""
    if quiet or not sys.stderr.isatty():
        return None

    def show(label, k, n):
        click.echo(f"\r\033[K  {label}: {k} / {n} simulations", err=True, nl=False)
        if k == n:
            click.echo("\r\033[K", err=True, nl=False)
    return show


@main.command("synth-impact")
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="Tracks file (CSV) to write; the block file (<stem>.block.toml) and the ground truth "
                   "(<stem>.truth.toml) are written beside it.")
@click.option("--noise", type=click.FloatRange(min=0.0), default=3.0e-4, show_default=True,
              help="Standard deviation of the Gaussian noise on each image coordinate (m).")
@click.option("--point-error", type=click.FloatRange(min=0.0), default=3.0e-4, show_default=True,
              help="Standard deviation of the offsets of the tracked points from the nominal corners (m).")
@click.option("--seed", type=click.IntRange(min=0), default=1, show_default=True, help="Seed of the noise.")
@click.option("--fps", type=click.FloatRange(min=1.0), default=1000.0, show_default=True,
              help="Frames per second of both cameras.")
@click.option("--before", type=click.FloatRange(min=0.0, min_open=True), default=0.1, show_default=True,
              help="Filmed time before the impact (s).")
@click.option("--after", type=click.FloatRange(min=0.0, min_open=True), default=0.1, show_default=True,
              help="Filmed time after the impact (s), cut at the next contact.")
@click.option("--camera-offset", type=click.FloatRange(min=0.0), default=4.0e-4, show_default=True,
              help="Delay of camera 2's frames after camera 1's (s; rounded to 1/(20 fps)).")
@click.option("--overwrite", is_flag=True, help="Replace existing files.")
def synth_impact_cmd(scenario, output, noise, point_error, seed, fps, before, after, camera_offset, overwrite):
    """Film a simulated impact of SCENARIO (one block): a tracks file with known parameters."""
    from .calibration.block import write_block
    from .calibration.errors import InputError
    from .calibration.kinematics import write_kinematics
    from .calibration.synth import synth_impact
    from .calibration.tracks import format_tracks
    from .scenario import ScenarioError
    out = Path(output)
    stem = out.with_suffix("")
    block_path, truth_path = Path(f"{stem}.block.toml"), Path(f"{stem}.truth.toml")
    if not overwrite:
        for p in (out, block_path, truth_path):
            if p.exists():
                _fail(f"{p}: expected a new file (or --overwrite), found an existing file")
    if out.parent and not out.parent.is_dir():
        _fail(f"{out}: expected an existing directory for the output, found no directory {out.parent}")
    try:
        s = synth_impact(scenario, fps=fps, noise=noise, seed=seed, before=before, after=after,
                         camera_offset=camera_offset, point_error=point_error)
    except (InputError, ScenarioError) as exc:
        _input_error(exc)
    info = s.info
    law = s.truth.truth
    comment = (f"dembox synth-impact {scenario}: noise {noise:g} m, point error {point_error:g} m, seed {seed}, "
               f"{fps:g} frames/s\ncontact law {law['pair'][0]}/{law['pair'][1]}: en2 = {law['en2']:g}, "
               f"mu = {law['mu']:g}, kn = {law['kn']:g} N/m, kt/kn = {law['kt_kn']:g}\n"
               "camera 1 looks along x: (horizontal, vertical) = (z, y); camera 2 along z: (x, y); metres")
    out.write_text(format_tracks(s.rows, comment), encoding="utf-8")
    write_block(s.block, block_path)
    write_kinematics(s.truth, truth_path)
    nxt = info["next_contact"]
    click.echo(f"impact at t = {info['impact_time']:.5f} s of the scenario (contact {info['contact_start']:.5f} to "
               f"{info['contact_end']:.5f} s; next contact: "
               f"{'none' if nxt is None else f'{nxt:.4f} s'}); frames: camera 1 {info['frames'][1]}, "
               f"camera 2 {info['frames'][2]}; dt = {info['dt']:.3g} s")
    click.echo(f"-> {out} ({info['rows']} rows), {block_path}, {truth_path}")


@main.command()
@click.argument("tracks", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="Impact kinematics file (TOML) to write (replaced if it exists).")
@click.option("--block", "block_file", type=click.Path(dir_okay=False), default=None,
              help="Block file (shape and the tracked points' nominal coordinates); default: "
                   "<tracks stem>.block.toml beside the tracks file.")
@click.option("--gravity", type=click.FloatRange(min=0.0, min_open=True), default=9.81, show_default=True,
              help="g (m/s2), along -y.")
@click.option("--point-prior", type=click.FloatRange(min=0.0, min_open=True), default=2.0e-3, show_default=True,
              help="Prior standard deviation of the tracked points around their nominal coordinates (m).")
@click.option("--fix-points", is_flag=True, help="Keep the tracked points at their nominal coordinates.")
@click.option("--continuous", is_flag=True,
              help="The paper's model: one pose at t = 0 for both flights (default: the flight after the "
                   "impact may start from a slightly different pose, the contact lasting ~1 ms).")
@click.option("--figures", "fig_dir", type=click.Path(file_okay=False), default=None,
              help="Also write the synchronisation (Fig. 5) and fit (Fig. 18) figures there (PNG).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def identify(tracks, output, block_file, gravity, point_prior, fix_points, continuous, fig_dir, as_json):
    """Kinematics at impact (Appendix B, E1) from the TRACKS of two orthogonal cameras."""
    from .calibration.block import read_block
    from .calibration.errors import InputError
    from .calibration.identify import identify as run_identify
    from .calibration.kinematics import write_kinematics
    from .calibration.tracks import read_tracks
    out = Path(output)
    if out.parent and not out.parent.is_dir():
        _fail(f"{out}: expected an existing directory for the output, found no directory {out.parent}")
    if block_file is None:
        block_file = str(Path(tracks).with_suffix("")) + ".block.toml"
        if not Path(block_file).is_file():
            _fail(f"--block: expected a block file (shape and tracked points; default {block_file}), "
                  "found no such file")
    try:
        tr = read_tracks(tracks)
        block = read_block(block_file)
        res = run_identify(tr, block, gravity=(0.0, -gravity, 0.0), point_prior=point_prior,
                           fix_points=fix_points, continuous=continuous)
    except InputError as exc:
        _input_error(exc)
    write_kinematics(res.kinematics, out)
    written = []
    if fig_dir:
        from .calibration.figures import identification_figures
        written = identification_figures(res, tr, fig_dir, Path(tracks).stem)
    k = res.kinematics
    s = res.summary
    if as_json:
        from .calibration.kinematics import _plain
        doc = _plain(k.as_doc())
        doc["summary"] = _plain({kk: v for kk, v in s.items()})
        doc["output"] = str(out)
        click.echo(json.dumps(doc, indent=2))
        return
    u = k.uncertainty
    click.echo(f"{tracks}: {s['observations']} coordinates ({s['frames_camera1']} frames on camera 1, "
               f"{s['frames_camera2']} on camera 2), points {', '.join(s['points'])}")
    for cam in (1, 2):
        c = k.cameras[cam]
        click.echo(f"  camera {cam}: impact at t = {c['impact_time']:.6f} s of its clock "
                   f"(parabolas: {c['parabola_impact_time']:.6f} s) +- {u[f'impact_time_camera{cam}_s']:.2g} s")

    def vec(name, unit, key):
        val = getattr(k, name)
        err = u.get(key)
        e = f"  (+- {', '.join(f'{x:.2g}' for x in err)})" if err else ""
        click.echo(f"  {name:<24} [{', '.join(f'{x:+.5f}' for x in val)}] {unit}{e}")
    vec("position", "m", "position_m")
    click.echo(f"  {'orientation':<24} [{', '.join(f'{x:+.5f}' for x in k.orientation)}] (quaternion, "
               f"+- {', '.join(f'{x:.2g}' for x in u['rotation_rad'])} rad)")
    vec("velocity_before", "m/s", "velocity_before_m_s")
    vec("angular_velocity_before", "rad/s", "angular_velocity_before_rad_s")
    vec("velocity_after", "m/s", "velocity_after_m_s")
    vec("angular_velocity_after", "rad/s", "angular_velocity_after_rad_s")
    click.echo(f"  E1 = {s['E1']:.4g} m2; residuals: rms {s['rms'] * 1e3:.3f} mm, max {s['max'] * 1e3:.3f} mm "
               f"({'converged' if s['converged'] else 'NOT converged: ' + s['message']})")
    for name, r in s["per_camera_point"].items():
        click.echo(f"    {name:<14} {r['rows']:>5} frames  rms {r['rms'] * 1e3:.3f} mm  max {r['max'] * 1e3:.3f} mm")
    click.echo("  points moved from their nominal place: "
               + ", ".join(f"{n} {d * 1e3:.2f} mm" for n, d in s["points_moved"].items()))
    for p in written:
        click.echo(str(p))
    click.echo(f"-> {out}")


@main.command()
@click.argument("calibration", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              help="NetCDF file to write (default: [output] netcdf).")
@click.option("--figures", "fig_dir", type=click.Path(file_okay=False), default=None,
              help="Directory for the PNG figures (default: [output] figures).")
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default=None,
              help="Result cache (default: [output] cache); completed simulations are never recomputed.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Workers of the local Dask cluster (default: one per core).")
@click.option("--scheduler", default=None, help="Address of an existing Dask scheduler (tcp://host:port).")
@click.option("--quiet", "-q", is_flag=True, help="No progress lines.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def calibrate(calibration, output, fig_dir, cache_dir, workers, scheduler, quiet, as_json):
    """Contact law (en2, mu, kn, kt_kn) minimising E2G over identified impacts (Section 3.3)."""
    from .calibration.config import load_calibration
    from .calibration.errors import InputError
    from .calibration.optimise import calibrate as run_calibration
    from .calibration.report import figures, table, to_dataset, write_dataset
    from .calibration.study import Study
    from .scenario import ScenarioError
    if workers is not None and scheduler is not None:
        _fail("--workers and --scheduler exclude each other")
    try:
        cfg = load_calibration(calibration)
    except InputError as exc:
        _input_error(exc)
    out = Path(output or cfg.netcdf)
    figs = Path(fig_dir or cfg.figures)
    cache = Path(cache_dir or cfg.cache)
    if out.parent and not out.parent.is_dir():
        _fail(f"{out}: expected an existing directory for the output, found no directory {out.parent}")
    log = None if quiet or as_json else (lambda s: click.echo(s, err=True))
    try:
        import tomli_w

        from .calibration.impact import scenario_doc
        from .calibration.objective import case_definition, prepared
        from .scenario import parse_scenario
        for i, im in enumerate(cfg.impacts):   # every impact readable and simulable before any worker starts
            case = prepared(case_definition(im.name, im.kinematics, cfg.block_material, cfg.block_density,
                                            im.target, horizon=cfg.horizon, clearance=cfg.clearance,
                                            dt_safety=cfg.dt_safety))
            law = {p: r.from_unit(0.5) for p, r in cfg.ranges.items()}
            try:
                parse_scenario(tomli_w.dumps(scenario_doc(case, law)), source=f"impacts[{i}]")
            except ScenarioError as exc:
                _fail(f"impacts[{i}] ({im.name}): the simulated scene: {exc}")
    except (InputError, ScenarioError) as exc:
        _input_error(exc)
    except ValueError as exc:
        _fail(str(exc))
    with Study(cache, workers=workers, scheduler=scheduler, progress=_study_progress(quiet or as_json)) as study:
        if log:
            log(f"dembox calibrate {calibration}: {len(cfg.impacts)} impacts, searching "
                f"{', '.join(cfg.free)}; cache {cache}")
        res = run_calibration(cfg, study, log=log)
        computed, cached = study.computed, study.cached
    ds = to_dataset(res, cfg)
    write_dataset(ds, out)
    written = figures(res, cfg, figs, out.stem)
    if as_json:
        from .calibration.kinematics import _plain
        click.echo(json.dumps(_plain({"optimum": res["optimum"], "E2G_m": res["E2G"], "summary": res["summary"],
                                      "truth": res["truth"], "simulations": res["simulations"],
                                      "computed": computed, "cached": cached, "output": str(out),
                                      "figures": [str(p) for p in written]}), indent=2))
        return
    click.echo(table(res, cfg))
    click.echo(f"  simulations: {computed} computed, {cached} from the cache ({cache})")
    for p in written:
        click.echo(str(p))
    click.echo(f"-> {out}")


@main.command()
@click.argument("sweep_file", metavar="SWEEP", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              help="NetCDF file to write (default: [output] netcdf).")
@click.option("--runs", "runs_dir", type=click.Path(file_okay=False), default=None,
              help="Directory of the run files (default: [output] runs); complete runs are never run again.")
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default=None,
              help="Result cache (default: <runs>/cache).")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Workers of the local Dask cluster (default: cores / threads).")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="Numba threads of each worker's runs (local cluster).")
@click.option("--scheduler", default=None, help="Address of an existing Dask scheduler (tcp://host:port).")
@click.option("--dry-run", is_flag=True, help="List the runs (and which are done) without running anything.")
@click.option("--quiet", "-q", is_flag=True, help="No progress lines.")
def sweep(sweep_file, output, runs_dir, cache_dir, workers, threads, scheduler, dry_run, quiet):
    """Parameter grids and seed ensembles of a scenario: every run's deposit metrics in one NetCDF."""
    from .calibration.errors import InputError
    from .calibration.report import write_dataset
    from .calibration.study import Study
    from .calibration.sweep import collect, load_sweep, run_documents, sweep_task, table
    if workers is not None and scheduler is not None:
        _fail("--workers and --scheduler exclude each other")
    try:
        cfg = load_sweep(sweep_file)
    except InputError as exc:
        _input_error(exc)
    out = Path(output or cfg.netcdf)
    runs = Path(runs_dir or cfg.runs).resolve()          # absolute: workers may run elsewhere
    cache = Path(cache_dir or cfg.cache or (runs / "cache"))
    combos = run_documents(cfg, runs)
    if dry_run:
        from .store import StoreError, read_run
        for idx, vals, _, path in combos:
            state = "missing"
            if Path(path).exists():
                try:
                    with read_run(path) as r:
                        state = r.status
                except (StoreError, OSError):
                    state = "unreadable"
            click.echo(f"{path}: {state}: " + ", ".join(f"{k} = {v}" for k, v in vals.items()))
        return
    if out.parent and not out.parent.is_dir():
        _fail(f"{out}: expected an existing directory for the output, found no directory {out.parent}")
    payloads = [{"scenario": text, "run": path, "source": str(cfg.scenario_path)} for _, _, text, path in combos]
    if not quiet:
        click.echo(f"dembox sweep {sweep_file}: {len(combos)} runs ("
                   + " x ".join(f"{d.name} {len(d.values)}" for d in cfg.dims) + f") -> {runs}", err=True)
    runs.mkdir(parents=True, exist_ok=True)
    if workers is None and scheduler is None:
        import os
        workers = max(1, (os.cpu_count() or 1) // threads)
    with Study(cache, workers=workers, scheduler=scheduler, threads_per_worker=1,
               worker_env={"NUMBA_NUM_THREADS": str(threads)},
               progress=_study_progress(quiet)) as study:
        results = study.map(sweep_task, payloads, label="runs")
        computed, cached = study.computed, study.cached
    ds = collect(cfg, combos, results)
    write_dataset(ds, out)
    click.echo(table(ds))
    click.echo(f"  runs: {computed} computed, {cached} from the cache ({cache})")
    click.echo(f"-> {out}")


# --------------------------------------------------------------------------- accuracy against cost
@main.group()
def study():
    """Error against run time: a scenario at several time steps (dt) or stiffnesses (kn) (docs/accuracy.md)."""


def _study_options(fn):
    """The options both `dembox study dt` and `dembox study kn` take."""
    opts = [
        click.option("--measure", type=click.Choice(["restitution", "trajectory", "deposit"]), default=None,
                     help="What to compare (default: from the scenario: deposit for a fill or several bodies; "
                          "one body: restitution without gravity, trajectory with it)."),
        click.option("--reference", default=None,
                     help="The reference: one of the values, or 'analytic' (restitution: en2; the default "
                          "where there is one). Default otherwise: the finest dt / the stiffest kn."),
        click.option("--window", type=float, default=0.1, show_default=True,
                     help="trajectory: the window after the impact over which the corners are compared (s)."),
        click.option("--seeds", default=None,
                     help="deposit: a seed ensemble (simulation.seed, e.g. 1,2,3,4,5) run at one value, "
                          "its spread set beside the errors."),
        click.option("--seeds-at", default=None,
                     help="The value at which the seed ensemble runs (default: the reference's)."),
        click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
                     help="NetCDF file (default: <scenario stem>_study_<dt|kn>.nc; replaced if it exists)."),
        click.option("--figure", type=click.Path(dir_okay=False), default=None,
                     help="PNG figure (default: the output's name with .png)."),
        click.option("--runs", "runs_dir", type=click.Path(file_okay=False), default=None,
                     help="Directory of the run files (default: <output stem>_runs beside the output)."),
        click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default=None,
                     help="Result cache (default: <runs>/cache); a cached run keeps the times of its first "
                          "computation."),
        click.option("--workers", type=click.IntRange(min=1), default=None,
                     help="Workers of the local Dask cluster (default 1: timings are only comparable with "
                          "one worker)."),
        click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
                     help="Numba threads of each run."),
        click.option("--scheduler", default=None, help="Address of an existing Dask scheduler (tcp://host:port)."),
        click.option("--quiet", "-q", is_flag=True, help="No progress lines."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def _run_study(kind, scenario, values, mode, *, measure, reference, window, seeds, seeds_at, output, figure,
               runs_dir, cache_dir, workers, threads, scheduler, quiet, pair=None):
    from .accuracy.figures import study_figure
    from .accuracy.study import StudyError, accuracy_task, collect, payloads, plan_study, table
    from .analysis.netcdf import write_dataset
    from .calibration.errors import InputError
    from .calibration.study import Study
    from .scenario import ScenarioError
    if workers is not None and scheduler is not None:
        _fail("--workers and --scheduler exclude each other")
    out = Path(output) if output else Path(f"{Path(scenario).stem}_study_{kind}.nc")
    fig = Path(figure) if figure else out.with_suffix(".png")
    for opt, p in (("--output", out), ("--figure", fig)):
        if p.parent and not p.parent.is_dir():
            _fail(f"{opt}: expected a file in an existing directory, found no directory {p.parent}")
    if out.resolve() == fig.resolve():
        _fail(f"--figure: expected a file other than the NetCDF output, found {fig}")
    runs = Path(runs_dir) if runs_dir else out.with_name(out.stem + "_runs")
    if runs.exists() and not runs.is_dir():
        _fail(f"--runs: expected a directory, found a file {runs}")
    try:
        plan = plan_study(kind, scenario, values, mode=mode, measure=measure, reference=reference, seeds=seeds,
                          seeds_at=seeds_at, window=window, pair=pair, runs_dir=runs, threads=threads)
    except (InputError, ScenarioError) as exc:
        _fail(str(exc))
    cache = Path(cache_dir) if cache_dir else runs / "cache"
    n = len(plan.runs) + len(plan.seed_runs)
    if not quiet:
        click.echo(f"dembox study {kind} {scenario}: {len(plan.runs)} runs ({plan.option} "
                   + ", ".join(f"{v:g}" for v in plan.values) + ")"
                   + (f" + {len(plan.seed_runs)} seeds" if plan.seed_runs else "")
                   + f", measure {plan.measure}, reference {plan.reference_text} -> {runs}", err=True)
    runs.mkdir(parents=True, exist_ok=True)
    if workers is None and scheduler is None:
        workers = 1
    try:
        with Study(cache, workers=workers, scheduler=scheduler, threads_per_worker=1,
                   worker_env={"NUMBA_NUM_THREADS": str(threads)}, progress=_study_progress(quiet)) as st:
            results = st.map(accuracy_task, payloads(plan), label="runs")
            computed, cached = st.computed, st.cached
    except Exception as exc:      # a run that failed (its message says why), or the cluster
        _fail(f"a run of the study failed: {exc}", 3)
    try:
        ds = collect(plan, results, workers=workers, command=" ".join(["dembox"] + sys.argv[1:]))
    except StudyError as exc:
        _fail(str(exc), exc.exit_code)
    except ValueError as exc:
        _fail(f"the study's answers cannot be compared: {exc}")
    write_dataset(ds, out)
    study_figure(ds, fig)
    click.echo(table(ds))
    click.echo(f"  runs: {computed} computed, {cached} from the cache ({cache}); of {n}")
    click.echo(f"-> {out}, {fig}")


@study.command("dt")
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("--dt", "dt_list", default=None, help="Time steps in seconds, comma-separated (simulation.dt).")
@click.option("--dt-fraction", "fraction_list", default=None,
              help="Fractions of the critical step, comma-separated, e.g. 0.02,0.05,0.1,0.25,0.5 "
                   "(simulation.dt = \"auto\" with dt_safety).")
@_study_options
def study_dt(scenario, dt_list, fraction_list, **kw):
    """Run SCENARIO at each time step: the error of its answer against the reference, and its wall time."""
    if (dt_list is None) == (fraction_list is None):
        _fail("--dt / --dt-fraction: expected exactly one of them, found "
              + ("both" if dt_list is not None else "neither"))
    if dt_list is not None:
        _run_study("dt", scenario, dt_list, "dt", **kw)
    else:
        _run_study("dt", scenario, fraction_list, "fraction", **kw)


@study.command("kn")
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("--kn", "kn_list", required=True,
              help="Normal stiffnesses in N/m, comma-separated, e.g. 1e4,1e5,1e6,1e7 (every kn of the scenario; "
                   "dt = \"auto\" follows kn).")
@click.option("--pair", default=None, help="Only this material pair's kn, 'a,b'.")
@_study_options
def study_kn(scenario, kn_list, pair, **kw):
    """Run SCENARIO at each stiffness kn: the error of its answer against the reference, and its wall time."""
    _run_study("kn", scenario, kn_list, "kn", pair=pair, **kw)


if __name__ == "__main__":          # python -m dembox.cli (python -m dembox also works)
    main()
