"""Command line: ``chuteflow run``, ``chuteflow config``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from .config import PRESETS, Config, ConfigError, from_dict, load, tomllib


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _apply_sets(cfg: Config, sets: list[str]) -> Config:
    """Apply ``--set section.key=value`` overrides and validate again."""
    if not sets:
        return cfg
    data = cfg.model_dump(exclude_none=True)
    for item in sets:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r}: expected section.key=value, e.g. contact.A=0.5")
        key, value = item.split("=", 1)
        section, name = key.strip().split(".", 1)
        data.setdefault(section, {})
        if not isinstance(data[section], dict):
            raise ConfigError(f"--set {item!r}: {section!r} is not a section")
        data[section][name] = _parse_value(value.strip())
        if name in ("N", "H") and section == "geometry":
            data[section].pop("H" if name == "N" else "N", None)
    data.pop("preset", None)
    return from_dict(data)


def _config_from_args(args: argparse.Namespace) -> Config:
    if args.config is None and getattr(args, "resume", False):
        saved = Path(args.output) / "config.toml"
        if saved.exists():
            args.config = str(saved)
    cfg = load(args.config, args.preset)
    cfg = _apply_sets(cfg, args.set or [])
    if args.threads is not None:
        cfg = _apply_sets(cfg, [f"engine.threads={args.threads}"])
    if getattr(args, "device", None):
        cfg = _apply_sets(cfg, [f'engine.device="{args.device}"'])
    return cfg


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

    c = sub.add_parser("config", help="print the resolved configuration as TOML")
    common(c)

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

    args = p.parse_args(argv)
    try:
        if args.command == "analyze":
            from .analyze import analyze_profile, analyze_run

            if args.profile:
                if args.theta is None or args.output is None:
                    raise ConfigError("analyze --profile needs --theta DEG and -o DIR")
                summary = analyze_profile(args.profile, args.theta, args.A, args.l, args.output)
            elif args.run_dir:
                summary = analyze_run(args.run_dir, args.output)
            else:
                raise ConfigError("analyze: give a run directory or --profile FILE.csv")
            keys = ("regime", "surface_height", "plug_thickness", "plug_thickness_err",
                    "plug_thickness_eq11", "omega")  # fmt: skip
            for k in keys:
                print(f"{k}: {summary.get(k)}")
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
            print(f"chuteflow: results in {out}")
            return 0
    except ConfigError as err:
        print(f"chuteflow: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # e.g. LAMMPS missing or failed
        print(f"chuteflow: {err}", file=sys.stderr)
        return 4
    return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
