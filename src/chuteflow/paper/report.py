"""``report.md`` of a paper sweep, from :data:`TEMPLATE`: the claims with their verdicts,
numbers and context, how steady the runs were, the figures and every member."""

from __future__ import annotations

import json
import time
from pathlib import Path
from string import Template

from ..files import atomic_write_text
from ..sweep import load_sweep, member_status, write_ke_panels, write_table
from . import figures
from .claims import claims
from .members import (
    HEIGHTS,
    Result,
    approach_gap,
    approach_wander,
    collect,
    ke_change,
    lasting_share,
)
from .plans import plan

TEMPLATE = Template("""\
# chuteflow paper report — scale `$scale`

Made $made by `$command`; $n_done of $n_all members done ($n_failed failed, $n_pending pending).

Scale: $note.

## The paper's claims and what these runs say

| claim | verdict | our numbers |
|---|---|---|
$claims_table

Steady members each claim rests on: $steady_members

Why, at this scale:

$why

How steady the runs were (SPEC §9): the regime rule and the relative change of the kinetic \
energy over each member's averaging window (with run.until = 'steady', the last \
run.average_time, judged as the run went; otherwise the final 30 % of the run); `unstable` \
means still accelerating when the run ended. A * after the KE change marks a member judged \
settled at 2 sigma over the last average_time (|change| + 2 err <= tol, what run.until = \
'steady' waits for; the change shown is over the whole window, lifetimes' span included); a \
member stopped at max_time is judged by the end-of-run rule (`analysis.END_RULE`: steady if \
|change| <= tol; beyond that the approach fit over the whole flow decides, since a small bed's \
KE wanders by more than tol over a window while it holds its level). Claims \
(i)-(v) read steady members only; the column `from` says which members continued another \
member's final state (`rest`: poured and settled). The column `gap` is how far the window's \
mean KE lies below the steady KE extrapolated by an exponential fit to the approach \
(`analysis.ApproachFit`, in %, with its error; negative: above it; `levelled`: within tol \
throughout its range): a trend under tol can still leave a slow approach far from its end. \
The column `wander` is how much means over a window's length scatter about that fit over the \
longest span fitted (`approach.wander`, in %, and how many such stretches): a wander slower \
than the window, which the window's own errors cannot see. \
`ke_panels.png` shows every member's KE with its window and the extrapolated steady KE.

Omega enters the figures and claims only where the modified-Bagnold fit determined it (kappa \
known to better than 100 % and at least 5 % of the Bagnold fit's kappa, Omega's error below \
max(|Omega|, 1)); the members table lists every fitted value ("> b": the 95 % lower bound where \
kappa is zero within its errors). "Omega(h/2) change across the window" is how much it moved \
within the averaging window (a line through the jackknife blocks): a levelled KE does not make \
a steady law. Every fitted number's error is the largest of the fit's own, a jackknife's over \
sixths of the window and, where the flow had held within tol of the window's KE for at least \
three windows' lengths, the number's scatter over those stretches (`window_scatter`; the \
column `windows` counts them, the averaging window included): the window-to-window wander.

## Figures

$figures

## Beyond the paper: the local rheology

$local_rheology

## Members

| member | studies | theta | A | H or N | kn | seed | from | status | regime | flow [tau] | \
KE change | gap [%] | wander [%] (stretches) | w [d] | eq. 11 [d] | \
Omega h/4, h/2, 3h/4 (> bound; (not determined)) | \
Omega(h/2) change across the window | windows | share > 0.3 tau |
|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|
$members
$paper_A""")


def _f3(v: float | None, fmt: str = ".3g") -> str:
    return "" if v is None else format(v, fmt)


def _omega_cell(r: Result, hk: str) -> str:
    # Determined: value +- error; kappa zero within its errors: "> " its 95 % lower bound.
    if (o := r.omega(hk)) is not None:
        return f"{o:.3g} +- {r.omega_err(hk):.2g}"
    if (b := r.omega_lower(hk)) is not None:
        return f"> {b:.3g}"
    return f"({_f3(r.get('omega', hk))})" if r.get("omega", hk) is not None else ""


def _member_row(r: Result) -> str:
    c = r.m.config
    om = ", ".join(_omega_cell(r, h) for h in HEIGHTS) if r.s else ""
    d = r.law_drift() if r.omega("h/2") is not None else None
    drift = "" if d is None else f"{d[0]:+.3g} +- {d[1]:.2g}"
    w = (f"{_f3(r.get('plug_thickness'), '.1f')} +- {_f3(r.get('plug_thickness_err'), '.1f')}"
         if r.get("plug_thickness") is not None else "")  # fmt: skip
    return (f"| {r.m.name} | {' '.join(r.m.studies)} | {c.run.theta:g} | {c.contact.A:g} | "
            f"{r.size:g} | {c.contact.kn:g} | {c.run.seed} | {r.m.start_from or 'rest'} | "
            f"{r.status} | {r.s.get('regime', '')} | {_f3(r.get('until', 'flow_time'), '.0f')} | "
            f"{ke_change(r)} | {approach_gap(r)} | {approach_wander(r)} | {w} | "
            f"{_f3(r.get('plug_thickness_eq11'), '.1f')} | {om} | {drift} | "
            f"{_f3(r.get('window_scatter', 'n'), '.0f')} | "
            f"{_lasting_cell(r)} |")


def _lasting_cell(r: Result) -> str:
    v, e = lasting_share(r)
    return _f3(v, ".3g") + (f" +- {_f3(e, '.2g')}" if e is not None else "")


def _trend_text(tr: dict) -> str:
    if not tr:
        return ""
    slope = tr["per_degree"]
    return (f" The offsets against theta, weighted by their errors: {100 * slope.value:+.1f} +- "
            f"{100 * slope.err:.1f} % per degree; chi^2 per degree of freedom "
            f"{tr['chi2_per_dof_no_offset']:.2f} about no offset ({tr['n']} members).")


def _local_rheology(res: list[Result], figdir: Path) -> tuple[str | None, str]:
    """The local law mu(I, Coh) over the steady members of one material (the most common kn;
    ``rheology.LocalRheology``, written to ``figures/local_rheology/``): the figure's path
    under ``figures/`` and the report's section."""
    from ..results import law_text
    from ..rheology import fit_runs, write_local_rheology

    steady = [r for r in res if r.status == "done" and r.steady]
    kns = [r.kn for r in steady]
    kn = max(set(kns), key=kns.count) if kns else None
    same = [r for r in steady if r.kn == kn]
    try:
        lr, runs = fit_runs([r.dir for r in same])
    except (ValueError, FileNotFoundError) as err:
        return None, f"Not fitted: {err}."
    write_local_rheology(lr, runs, figdir / "local_rheology")
    rows = "\n".join(
        f"| {q['run']} | {q['theta']:g} | {q['A']:g} | {100 * q['I_offset']:+.1f} +- "
        f"{100 * q['I_offset_err']:.1f} | {q['plug_thickness']:.2f} +- "
        f"{q['plug_thickness_err']:.2f} | {q['plug_thickness_rheology']:.2f} +- "
        f"{q['plug_thickness_rheology_err']:.2f} | {q['plug_thickness_left_out']:.2f} | "
        f"{q['plug_thickness_yield']:.2f} | {q['plug_thickness_eq11']:.2f} | "
        f"{100 * q['velocity_offset']:+.1f} +- {100 * q['velocity_offset_err']:.1f} | "
        f"{q['phi_offset']:+.4f} +- {q['phi_offset_err']:.4f} |"
        for q in lr.per_run)  # fmt: skip
    bh = lr.by_height
    base = "; ".join(f"{z:g} d, {p:+.4f} +- {e:.4f}" for z, p, e in zip(
        bh["z"][:2], bh["phi_offset"][:2], bh["phi_offset_err"][:2], strict=True))
    text = (
        "One steady chute has mu = tan theta at every height, so a member's own mu(I) fit "
        "only confirms the momentum balance; the members together trace the local law. "
        f"Over the {len(runs)} steady members with kn = {kn:g} (`chuteflow rheology`, "
        f"`figures/local_rheology/`): mu = {law_text(lr.friction)}, with Coh = F_max / (d^2 "
        f"sigma_zz); rms residual {lr.rms[0]:.2g}; phi = {law_text(lr.dilatancy)}, rms "
        f"residual {lr.rms[1]:.2g}, phi - phi_law by the base ({base}; the bottom panels of "
        "`local_rheology.png`). Errors: the larger of the fit's and the "
        "jackknife's over members. Per member: how far its I lies off the law (in %; > 0 "
        "faster); the plug found by the measurement's rule (shear rate under a tenth of its "
        "peak) on the shear rate the law gives on the member's sigma_zz, from the law fitted "
        "to all members and to all but this one; and the yield line's plug, where Coh reaches "
        "the law's stop value (I = 0); and how far the velocity gained from its lowest state "
        "point to its surface lies off the law's shear rate integrated over the same "
        "(`velocity_from_law.png`); and the mean of its phi - phi_law." + _trend_text(
            lr.offset_trend) + "\n\n"
        "| member | theta | A | I off the law [%] | w measured [d] | w from the law [d] | "
        "w, law without it [d] | w, yield line [d] | eq. 11 [d] | u_s off the law [%] | "
        "phi off the law |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n" + rows)
    return "local_rheology/local_rheology.png", text


def make_report(outdir: str | Path, scale: str | None = None, command: str | None = None,
                reanalyze: bool = False) -> Path:  # fmt: skip
    """Figures, ``claims.json`` and ``report.md`` from what the sweep has finished (pending
    members are listed). ``reanalyze`` runs ``chuteflow analyze`` on every finished member
    first, and writes ``sweep.csv`` again (after a change to the analysis; the runs
    themselves are not touched)."""
    out = Path(outdir)
    if scale is None:
        f = out / "paper_scale.txt"
        scale = f.read_text().strip() if f.exists() else "laptop"
    pl = plan(scale)
    if reanalyze:
        from ..analyze import analyze_run

        sw = load_sweep(out / "sweep.toml")
        for m in sw.members:
            d = out / "members" / m.name
            if member_status(d).get("status") == "done":
                analyze_run(d)
        write_table(sw, out)  # sweep.csv from the new summaries
    _, res = collect(out)
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    note = pl.note
    figs = [
        figures.fig2_phase(res, figdir / "fig2_phase_diagram", note),
        figures.fig3_profiles(res, pl, figdir / "fig3_velocity_profiles", note),
        figures.fig4_plug(res, pl, figdir / "fig4_plug_thickness", note),
        figures.fig5_fits(res, pl, figdir / "fig5_bagnold_fits", note),
        figures.fig6_omega(res, pl, figdir / "fig6_omega_vs_A", note),
        figures.fig7_kn(res, figdir / "fig7_omega_vs_kn", note),
        figures.fig8_lifetimes(res, pl, figdir / "fig8_contact_lifetimes", note),
    ]
    ke = write_ke_panels(load_sweep(out / "sweep.toml"), out, figdir / "ke_panels")
    figs.append(ke.name if ke else None)
    lr_fig, lr_text = _local_rheology(res, figdir)
    figs.append(lr_fig)
    cl = claims(res, pl)
    atomic_write_text(out / "claims.json", json.dumps([c.to_dict() for c in cl], indent=1))

    def tag(c) -> str:
        return c.claim.split(")")[0] + ")"

    text = TEMPLATE.substitute(
        scale=scale, made=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        command=command or f"chuteflow paper --scale {scale} -o {outdir}",
        n_done=sum(r.status == "done" for r in res), n_all=len(res),
        n_failed=sum(r.status == "failed" for r in res),
        n_pending=sum(r.status not in ("done", "failed") for r in res), note=note,
        claims_table="\n".join(f"| {c.claim} | **{c.verdict}** | {c.numbers} |" for c in cl),
        steady_members="; ".join(f"{tag(c)} {c.steady_members or '?'}" for c in cl),
        why="\n".join(f"- {tag(c)} {c.context}" for c in cl),
        figures="\n".join(f"![{f}](figures/{f})" for f in figs if f),
        members="\n".join(_member_row(r) for r in res), local_rheology=lr_text,
        paper_A=("\nA at this scale and the paper's A it stands for: "
                 + ", ".join(f"{a:g} ~ {b:g}" for a, b in pl.paper_A.items()) + "\n")
        if pl.paper_A else "",
    )  # fmt: skip
    atomic_write_text(out / "report.md", text)
    return out / "report.md"
