"""Command line: ``chuteflow run | config | analyze | steadiness | rheology | replicates |
lammps | sweep | paper``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from .config import (
    PRESETS,
    Config,
    ConfigError,
    apply_overrides,
    continuation,
    load,
    tomllib,
)
from .rheology import DEFAULT_TERMS, TERMS


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _apply_sets(cfg: Config, sets: list[str]) -> Config:
    """Apply ``--set section.key=value`` overrides and validate again."""
    over: dict[str, Any] = {}
    for item in sets:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r}: expected section.key=value, e.g. contact.A=0.5")
        key, value = item.split("=", 1)
        over[key.strip()] = _parse_value(value.strip())
    return apply_overrides(cfg, over)


def _config_from_args(args: argparse.Namespace) -> Config:
    if args.config is None and getattr(args, "resume", False):
        saved = Path(args.output) / "config.toml"
        if saved.exists():
            args.config = str(saved)
    cfg = _base_config(args)
    if getattr(args, "start_from", None):  # first: --set run.replicate needs it
        cfg = apply_overrides(cfg, {"run.start_from": str(Path(args.start_from).resolve())})
    cfg = _apply_sets(cfg, args.set or [])
    if args.threads is not None:
        cfg = _apply_sets(cfg, [f"engine.threads={args.threads}"])
    if getattr(args, "device", None):
        cfg = _apply_sets(cfg, [f'engine.device="{args.device}"'])
    if getattr(args, "until", None):
        cfg = apply_overrides(cfg, {"run.until": args.until})
    if getattr(args, "replicate", None):
        cfg = _replicated(cfg, *args.replicate)
    return cfg


def _base_config(args: argparse.Namespace) -> Config:
    """What a command builds on: its configuration file, else its preset; for ``--start-from
    DIR`` with neither, ``config.continuation(DIR)``: the parent's own configuration, which
    ``--set`` then changes."""
    parent = getattr(args, "start_from", None)
    if args.config is not None or args.preset is not None or parent is None or not (
            Path(parent) / "config.toml").exists():  # fmt: skip
        return load(args.config, args.preset)  # a missing parent: refused by the runner
    return continuation(parent)


def _replicated(cfg: Config, nx: int, ny: int) -> Config:
    """``--replicate NX NY``: run.replicate, and the geometry of the parent tiled so."""
    over: dict[str, Any] = {"run.replicate": [nx, ny]}
    parent = Path(str(cfg.run.start_from)) / "config.toml" if cfg.run.start_from else None
    if parent is not None and parent.exists():
        g = load(parent).geometry.replicated(nx, ny)
        over.update({f"geometry.{k}": v for k, v in g.model_dump().items() if v is not None})
    return apply_overrides(cfg, over)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="chuteflow",
        description="DEM of cohesive granular chute flow (Brewster et al., PRE 72, 061301).",
    )
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("config", nargs="?", help="TOML configuration (default: preset 'quick')")
        sp.add_argument("--preset", choices=sorted(PRESETS), help="preset the config builds on")
        sp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                        help="override one setting, e.g. --set contact.A=0.5 (repeatable)")
        sp.add_argument("--threads", type=int, help="Numba threads (0 = all cores)")
        sp.add_argument("--device", choices=("cpu", "cuda"), help="backend (engine.device)")

    r = sub.add_parser("run", help="set up, settle, tilt and run a chute")
    common(r)
    r.add_argument("-o", "--output", required=True, help="output directory")
    r.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
    r.add_argument("--overwrite", action="store_true", help="start again in a used DIR")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--until", choices=("steps", "steady"),
                   help="run.until: 'steady' runs until the regime is known (run.max_time at "
                   "most) and averages over the last run.average_time")
    r.add_argument("--start-from", metavar="DIR",
                   help="run.start_from: continue from that finished run's final state, with "
                   "its configuration where no file or --preset is given (--set changes theta, "
                   "A, kn, ...; the geometry stays)")
    r.add_argument("--replicate", type=int, nargs=2, metavar=("NX", "NY"),
                   help="with --start-from: tile its final state NX x NY times along x and y "
                   "(run.replicate; the geometry follows from the parent's)")

    c = sub.add_parser("config", help="print the resolved configuration as TOML")
    common(c)
    c.add_argument("--start-from", metavar="DIR",
                   help="the configuration `chuteflow run --start-from DIR` would run")

    lm = sub.add_parser("lammps", help="the same configuration under LAMMPS (pip lammps, mpich)")
    lsub = lm.add_subparsers(dest="lammps_command", required=True)
    le = lsub.add_parser("export", help="set up in chuteflow, write data file + input deck")
    common(le)
    le.add_argument("-o", "--output", required=True, help="output directory")
    lr = lsub.add_parser("run", help="export, run under mpirun, convert the output")
    common(lr)
    lr.add_argument("-o", "--output", required=True, help="output directory")
    lr.add_argument("--np", type=int, default=1, help="MPI ranks")

    an = sub.add_parser("analyze", help="regime, plug, Bagnold fits, Omega, stress rheology")
    an.add_argument("run_dir", nargs="?", help="a chuteflow run directory")
    an.add_argument("--profile", help="analyse a profile CSV instead (columns z,phi,vx; z in d "
                    "from the base)")
    an.add_argument("--theta", type=float, help="inclination [deg] (with --profile)")
    an.add_argument("--A", type=float, default=0.0, help="cohesion A (with --profile)")
    an.add_argument("--l", type=float, default=0.01, help="well width l [d] (with --profile)")
    an.add_argument("-o", "--output", help="output directory (default RUN_DIR/analysis)")
    an.add_argument("--window", type=float, nargs=2, metavar=("T0", "T1"),
                    help="average the profile windows ending in (T0, T1] tau (the clock of "
                    "thermo.csv) and judge the regime there (default: the final 30 %% of the "
                    "flow)")

    st = sub.add_parser("steadiness", help="how far a KE series is from its steady value, by "
                        "extrapolating its approach (analysis.ApproachFit)")
    st.add_argument("source", help="a run directory, or a CSV with columns time, ke_per_grain "
                    "(and optionally member, in_window: a sweep's ke_panels.csv)")
    st.add_argument("--csv", help="also write the table to this CSV file")
    st.add_argument("--plot", help="also draw every series with its fit to this PNG file")
    st.add_argument("--tol", type=float, default=None, help="gap counted as levelled "
                    "(default: run.steady_tol's default, 0.05)")

    rh = sub.add_parser("rheology", help="the local law mu(I, Coh), phi(I, Coh) over several "
                        "steady runs, and the plugs its yield line predicts")
    rh.add_argument("run_dirs", nargs="*", help="analysed run directories (3 or more, at two or "
                    "more angles)")
    rh.add_argument("--inputs", metavar="DIR", help="the inputs/ an earlier chuteflow "
                    "rheology stored (or its output directory): its runs fitted and held out "
                    "as then, beside any run directories and --held-out runs given")
    rh.add_argument("-o", "--output", required=True, help="output directory")
    rh.add_argument("--terms", default=",".join(DEFAULT_TERMS), help="the law's terms beside "
                    f"its constant, from {', '.join(TERMS)} (default: %(default)s)")
    rh.add_argument("--include-unsteady", action="store_true", help="keep runs the regime "
                    "rule did not call steady")
    rh.add_argument("--held-out", nargs="+", default=[], metavar="RUN", help="analysed runs "
                    "the law predicts but is not fitted to (another depth, angle or size); "
                    "give them after the fitted runs")
    rh.add_argument("--base-layer", type=float, default=0.0, metavar="D", help="leave out "
                    "the state points less than D [d] above the base, the rough base's "
                    "boundary layer (default: %(default)s; by_height shows it either way)")

    rp = sub.add_parser("replicates", help="runs that differ only in run.seed: every "
                        "number's scatter between them against its quoted error")
    rp.add_argument("run_dirs", nargs="+", help="analysed run directories (2 or more of one "
                    "state point; several state points are grouped)")
    rp.add_argument("-o", "--output", required=True, help="output directory")
    rp.add_argument("--include-unsteady", action="store_true", help="keep runs the regime "
                    "rule did not call steady")

    def cluster(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("-o", "--output", required=True, help="output directory")
        sp.add_argument("--scheduler", help="address of a running Dask scheduler (default: a "
                        "LocalCluster on this machine)")
        sp.add_argument("--workers", type=int, help="LocalCluster worker processes (default: "
                        "cores / threads, at most the members to run)")
        sp.add_argument("--threads", type=int, help="Numba threads per member (default: "
                        "cores / workers)")
        sp.add_argument("--serial", action="store_true", help="run members one by one in this "
                        "process, without Dask")
        sp.add_argument("--quiet", action="store_true", help="no progress lines")

    sw = sub.add_parser("sweep", help="many runs over configuration keys, on Dask")
    sw.add_argument("sweep_file", help="sweep TOML (see chuteflow.sweep)")
    cluster(sw)

    pa = sub.add_parser("paper", help="the sweeps, figures and report of the paper's Figs. 2-8")
    pa.add_argument("--scale", choices=("smoke", "laptop", "full"), default="smoke")
    pa.add_argument("--plan-only", action="store_true",
                    help="write DIR/sweep.toml and stop (e.g. to run it elsewhere)")
    pa.add_argument("--report-only", action="store_true",
                    help="figures and report from the members finished so far")
    pa.add_argument("--reanalyze", action="store_true",
                    help="with --report-only: analyse every finished member again first")
    cluster(pa)

    args = p.parse_args(argv)
    try:
        if getattr(args, "output", None) is not None:
            _output_dir(args.output)
        if args.command in ("sweep", "paper"):
            return _sweep_or_paper(args)
        if args.command == "analyze":
            from .analyze import (
                analyze_profile,
                analyze_run,
                approach_text,
                errors_text,
                ke_text,
                omega_text,
                plug_text,
            )
            from .results import judged_at_end

            if args.profile:
                if args.window:
                    raise ConfigError("analyze --window needs a run directory (a profile CSV "
                                      "has no time)")
                if args.theta is None or args.output is None:
                    raise ConfigError("analyze --profile needs --theta DEG and -o DIR")
                summary = analyze_profile(args.profile, args.theta, args.A, args.l, args.output)
            elif args.run_dir:
                summary = analyze_run(args.run_dir, args.output, window=args.window)
            else:
                raise ConfigError("analyze: give a run directory or --profile FILE.csv")
            keys = ("regime", "surface_height", "plug_thickness", "plug_thickness_err",
                    "plug_edge", "plug_thickness_eq11")  # fmt: skip
            for k in keys:
                print(f"{k}: {summary.get(k)}")
            print(ke_text(summary))
            print(plug_text(summary))
            print(omega_text(summary))
            rule = summary.get("regime_rule") or {}
            if rule.get("reason") and judged_at_end(summary):
                print(f"regime by the end-of-run rule: {rule['reason']}")
            print(approach_text(summary.get("approach")))
            print(errors_text(summary))
            d = summary.get("plug_density") or {}
            if d.get("jump") is not None and d.get("jump_err") is not None:
                print(f"plug_density: top layer phi {d['phi_top']:.4f}, below {d['phi_below']:.4f}"
                      f", jump {d['jump']:+.4f} +- {d['jump_err']:.4f}")  # fmt: skip
            m, f = summary.get("mu_I_fit") or {}, summary.get("phi_I") or {}
            if m.get("a") is not None and f.get("b") is not None:
                print(f"rheology: mu = {m['mu_0']:.3f} + {m['a']:.3g} I, phi = {f['phi_0']:.3f} "
                      f"- {f['b']:.3g} I, I in {m['I_min']:.3g}-{m['I_max']:.3g}")  # fmt: skip
            return 0
        if args.command == "rheology":
            from .results import law_text
            from .rheology import fit_runs, store_inputs, stored_inputs, write_local_rheology

            terms = _terms(args.terms)
            if not (args.run_dirs or args.inputs):
                raise ConfigError("rheology: give run directories or --inputs DIR")
            try:
                fitted, held = stored_inputs(args.inputs) if args.inputs else ([], [])
                fitted, held = fitted + args.run_dirs, held + args.held_out
                lr, runs = fit_runs(fitted, terms, args.include_unsteady, held,
                                    args.base_layer)  # fmt: skip
            except (ValueError, FileNotFoundError) as err:
                raise ConfigError(f"rheology: {err}") from None
            write_local_rheology(lr, runs, args.output)
            store_inputs(fitted, held, args.output)
            print(f"mu = {law_text(lr.friction)}\nphi = {law_text(lr.dilatancy)}"
                  + (f"\n(state points under {lr.base_layer:g} d above the base left out)"
                     if lr.base_layer else ""))  # fmt: skip
            bh = lr.by_height
            for k in range(min(len(bh["z"]), 4)):  # the base's layer, if it has one
                print(f"{bh['z'][k]:g} d above the base ({bh['runs'][k]} runs): phi "
                      f"{bh['phi_offset'][k]:+.4f} +- {bh['phi_offset_err'][k]:.4f}, mu "
                      f"{bh['mu_offset'][k]:+.4f} +- {bh['mu_offset_err'][k]:.4f} off the "
                      "laws")  # fmt: skip
            tr = lr.offset_trend
            if tr:
                slope = tr["per_degree"]
                print(f"offsets against theta: {100 * slope.value:+.1f} +- "
                      f"{100 * slope.err:.1f} % per deg (chi2/dof {tr['chi2_per_dof']:.2f} "
                      f"about the line, {tr['chi2_per_dof_no_offset']:.2f} about none; "
                      f"{tr['n']} runs)")  # fmt: skip
            if lr.undetermined_without:
                print("chuteflow rheology: no errors: without "
                      f"{', '.join(lr.undetermined_without)} the other runs do not fix the law "
                      "(add runs at more angles)")  # fmt: skip
            for q in lr.per_run + lr.held_out:
                print(f"{q['run']}{'' if q['fitted'] else ' (held out)'}: theta "
                      f"{q['theta']:g}, A {q['A']:g} ({q['steadiness']}): I "
                      f"{100 * q['I_offset']:+.1f} +- {100 * q['I_offset_err']:.1f} % off the "
                      f"law; surface velocity {q['surface_velocity']:.2f} measured, "
                      f"{q['surface_velocity_law']:.2f} +- {q['surface_velocity_law_err']:.2f} "
                      f"from the law ({100 * q['velocity_offset']:+.1f} +- "
                      f"{100 * q['velocity_offset_err']:.1f} %); phi {q['phi_offset']:+.4f} "
                      f"+- {q['phi_offset_err']:.4f} off the dilatancy law; plug "
                      f"{q['plug_thickness']:.2f} measured, "
                      f"{q['plug_thickness_rheology']:.2f} +- "
                      f"{q['plug_thickness_rheology_err']:.2f} from the law"
                      + (f", {q['plug_thickness_left_out']:.2f} without the run"
                         if q["fitted"] else "")
                      + f", {q['plug_thickness_eq11']:.2f} eq. 11")  # fmt: skip
            for key, t in lr.held_out_test.items():
                # phi's offset is in phi itself; the others are relative
                k, f, u = (1, ".4f", "") if key == "phi_offset" else (100, ".1f", " %")
                print(f"held out, {key}: weighted mean {k * t['mean'].value:+{f}} +- "
                      f"{k * t['mean'].err:{f}}{u}, chi2/dof {t['chi2_per_dof']:.2f} about 0 "
                      f"({t['n']} runs; the fitted runs' rms {k * t['fitted_rms']:{f}}{u})")
                b = t.get("with_bed_scatter")
                if b:
                    print(f"  with the scatter between realisations of a bed, "
                          f"{k * b['bed_scatter']:{f}}{u} ({b['bed_scatter_dof']} dof): mean "
                          f"{k * b['mean'].value:+{f}} +- {k * b['mean'].err:{f}}{u}, chi2/dof "
                          f"{b['chi2_per_dof']:.2f} over {b['n_state_points']} state points "
                          f"(p = {b['p']:.2g})")  # fmt: skip
            print(f"chuteflow: results in {args.output}")
            return 0
        if args.command == "replicates":
            from .replicates import HEADLINE, compare_runs, write_replicates

            try:
                rep = compare_runs(args.run_dirs, args.include_unsteady)
            except (ValueError, FileNotFoundError) as err:
                raise ConfigError(f"replicates: {err}") from None
            write_replicates(rep, args.output)
            for g, names in rep.groups.items():
                print(f"{g}: {', '.join(names)}")
                for row in (r for k in HEADLINE for r in rep.rows
                            if r["group"] == g and r["key"] == k):  # fmt: skip
                    quoted = (f"quoted +- {row['quoted']:.2g}" if math.isfinite(row["quoted"])
                              else "none quoted")  # fmt: skip
                    if row.get("beyond_hi") == 0.0:
                        quoted += "; none beyond the errors"
                    elif "beyond" in row:
                        quoted += (f"; beyond the errors +- {row['beyond']:.2g}, 68 %: "
                                   f"{row['beyond_lo']:.2g}-{row['beyond_hi']:.2g}")
                    print(f"  {row['key']}: {row['mean']:.4g}, between realisations +- "
                          f"{row['sd']:.2g} ({quoted})")
            for key, q in rep.pooled.items():
                print(f"{key}: scatter / quoted error {q['ratio']:.2f} (68 %: "
                      f"{q['ratio_lo']:.2f}-{q['ratio_hi']:.2f}; chi2 {q['chi2']:.1f} for "
                      f"{q['dof']} dof, p = {q['p']:.2g})")  # fmt: skip
            under = [k for k, q in rep.pooled.items() if q["ratio_lo"] > 1]
            over = [k for k, q in rep.pooled.items() if q["ratio_hi"] < 1]
            print(f"quoted errors too small (the 68 % interval above 1): {', '.join(under) or '-'}"
                  f"\nquoted errors too large (below 1): {', '.join(over) or '-'}")
            print(f"chuteflow: results in {args.output}")
            return 0
        if args.command == "steadiness":
            from .analyze import approach_text, steadiness
            from .config import from_dict
            from .files import write_csv

            try:  # the schema's bounds on run.steady_tol
                tol = from_dict({"run": {"steady_tol": args.tol}} if args.tol is not None
                                else {}).run.steady_tol  # fmt: skip
            except ConfigError as err:
                raise ConfigError(f"steadiness --tol {args.tol}: {err}") from None
            rows = steadiness(args.source, tol, args.plot)
            for r in rows:
                print(f"{r['member']}: {approach_text(r)}; regime by the end-of-run rule "
                      f"{r['regime_reason']}")
            if args.csv:
                write_csv(Path(args.csv), rows=rows)
            return 0
        if args.command == "lammps":
            from . import lammps

            cfg = _config_from_args(args)
            if args.lammps_command == "export":
                out = lammps.export(cfg, args.output)
            else:
                lammps.lmp_executable()  # a clear message before any work if LAMMPS is absent
                out = lammps.run(cfg, args.output, args.np)
                print(f"chuteflow: analyse with: chuteflow analyze --profile {out}/profile.csv "
                      f"--theta {cfg.run.theta} --A {cfg.contact.A} --l {cfg.contact.l} "
                      f"-o {out}/analysis")  # fmt: skip
            print(f"chuteflow: LAMMPS files in {out}")
            return 0
        if args.command == "config":
            cfg = _config_from_args(args)
            sys.stdout.write(cfg.to_toml())
            return 0
        if args.command == "run":
            cfg = _config_from_args(args)
            from .engine import BlowUpError
            from .runner import run_job

            try:
                out = run_job(cfg, args.output, resume=args.resume, progress=not args.quiet,
                              overwrite=args.overwrite)  # fmt: skip
            except BlowUpError as err:
                print(f"chuteflow: the run blew up: {err}", file=sys.stderr)
                return 3
            except KeyboardInterrupt:
                print(f"\nchuteflow: interrupted; continue with --resume -o {args.output}",
                      file=sys.stderr)  # fmt: skip
                return 130
            import json

            from .analyze import approach_text, errors_text, ke_text, omega_text, plug_text

            halt = out / "halt.json"
            if halt.exists():
                h = json.loads(halt.read_text())
                print(f"chuteflow: stopped {h['regime']} after {h['flow_time']:.1f} tau of flow "
                      f"({h['reason']})")  # fmt: skip
            summary = out / "analysis" / "summary.json"
            if summary.exists():
                s = json.loads(summary.read_text())
                print(f"chuteflow: {ke_text(s)}; {approach_text(s.get('approach'))}")
                print(f"chuteflow: {errors_text(s)}")
                print(f"chuteflow: {plug_text(s)}; side view in analysis/snapshot.png")
                print(f"chuteflow: {omega_text(s)}")
            print(f"chuteflow: results in {out}")
            return 0
    except ConfigError as err:
        print(f"chuteflow: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # e.g. LAMMPS missing or failed
        print(f"chuteflow: {err}", file=sys.stderr)
        return 4
    return 1


def _terms(text: str) -> tuple[str, ...]:
    terms = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in terms if t not in TERMS]
    if bad or not terms or len(set(terms)) < len(terms):
        raise ConfigError(f"rheology --terms {text}: give distinct terms from "
                          f"{', '.join(TERMS)}, comma-separated")
    return terms


def _output_dir(path: str) -> None:
    """Refuse, in one line and before any work, an output directory that cannot be made."""
    import os

    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ConfigError(f"-o {path}: exists and is not a directory")
        return
    up = p.parent
    while not up.exists():
        up = up.parent
    if not up.is_dir():
        raise ConfigError(f"-o {path}: cannot make this directory: {up} is not a directory")
    if not os.access(up, os.W_OK | os.X_OK):
        raise ConfigError(f"-o {path}: cannot make this directory: no permission in {up}")
    try:  # what access() cannot tell (a read-only or virtual file system): try, undo
        p.mkdir(parents=True)
    except OSError as err:
        raise ConfigError(f"-o {path}: cannot make this directory: {err.strerror}") from None
    made = p
    while made != up:
        made.rmdir()
        made = made.parent


def _sweep_or_paper(args: argparse.Namespace) -> int:
    kw = {"scheduler": args.scheduler, "workers": args.workers, "threads": args.threads,
          "serial": args.serial, "progress": not args.quiet}  # fmt: skip
    for k in ("workers", "threads"):
        if kw[k] is not None and kw[k] < 1:
            raise ConfigError(f"--{k} {kw[k]}: allowed: 1 or more")
    try:
        if args.command == "sweep":
            from .sweep import load_sweep, run_sweep

            table = run_sweep(load_sweep(args.sweep_file), args.output, **kw)
            print(f"chuteflow: sweep table in {table}")
            return 0
        from .paper import make_report, run_paper

        if args.report_only:
            path = make_report(args.output, args.scale, reanalyze=args.reanalyze)
        else:
            path = run_paper(args.scale, args.output, plan_only=args.plan_only, **kw)
        print(f"chuteflow: {path}")
        return 0
    except KeyboardInterrupt:
        print("\nchuteflow: interrupted; run the same command again to continue "
              "(finished members are kept, the others resume)", file=sys.stderr)  # fmt: skip
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
