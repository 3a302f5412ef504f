"""The scatter between realisations against the bed's footprint: two state points that differ
only in Lx x Ly (``chuteflow replicates`` over both, its ``replicates.csv``).

Each realisation has its own rough base and its own packing. If a number's scatter between
realisations came from patches of base and bed much smaller than the footprint, each acting
independently, it would fall as 1 / sqrt(area): by 2 from 10 x 10 d to 20 x 20 d. Per number
this prints both footprints' mean, scatter between realisations (sd) and median quoted error,
the ratio of the scatters with its 68 % interval (F distribution) and the p-values of an equal
scatter and of the 1 / sqrt(area) one, and the difference of the means (Welch's t): does the
smaller footprint hold the same flow? Writes ``footprint.csv`` (with the scatter beyond the
quoted errors, ``beyond``, of each) and ``footprint.png``.

Usage: python reports/replicates/footprint.py FOLDER_WITH_REPLICATES_CSV [-o OUT]
"""

from __future__ import annotations

import argparse
import csv
import math
import re
from pathlib import Path

from scipy import stats

#: The numbers printed (footprint.csv has every number both footprints share).
SHOWN = ("regime_rule.ke_per_grain", "approach.ke_inf", "plug_thickness",
         "modified_bagnold.v_slip", "modified_bagnold.beta", "linear_share.h/2",
         "stress_fit.linear_share.h/2", "contact_lifetimes.survival_0.3tau",
         "until.flow_time")  # fmt: skip


def area(label: str) -> float:
    """The footprint of a ``chuteflow replicates`` group label ("..., 10 x 10 d") [d^2]."""
    m = re.search(r"([\d.]+) x ([\d.]+) d'*$", label)
    if m is None:
        raise ValueError(f"group {label!r}: no footprint 'Lx x Ly d' at its end")
    return float(m.group(1)) * float(m.group(2))


def two_sided(f: float, d1: int, d2: int) -> float:
    """The two-sided p-value of a variance ratio f under F(d1, d2)."""
    return float(min(1.0, 2 * min(stats.f.cdf(f, d1, d2), stats.f.sf(f, d1, d2))))


def compare(rows: list[dict[str, str]]) -> tuple[list[dict[str, float | str]], float]:
    """Per number the small footprint's group against the large one's; and the area ratio."""
    groups = sorted({r["group"] for r in rows}, key=area)
    if len(groups) != 2:
        raise ValueError(f"{len(groups)} state points, 2 needed (one footprint each)")
    small, large = groups
    ratio_area = area(large) / area(small)
    by = {(r["group"], r["key"]): r for r in rows}
    out = []
    for key in dict.fromkeys(r["key"] for r in rows):
        a, b = by.get((small, key)), by.get((large, key))
        if a is None or b is None:
            continue
        na, nb = int(a["n"]), int(b["n"])
        sa, sb = float(a["sd"]), float(b["sd"])
        ma, mb = float(a["mean"]), float(b["mean"])
        row: dict[str, float | str] = {"key": key, "unit": a["unit"], "n_small": na,
                                       "n_large": nb, "mean_small": ma, "mean_large": mb,
                                       "sd_small": sa, "sd_large": sb,
                                       "quoted_small": float(a["quoted"] or "nan"),
                                       "quoted_large": float(b["quoted"] or "nan"),
                                       "beyond_small": float(a.get("beyond") or "nan"),
                                       "beyond_large": float(b.get("beyond") or "nan")}
        if sa > 0 and sb > 0:
            f = (sa / sb) ** 2  # F(na - 1, nb - 1) under an equal scatter
            d1, d2 = na - 1, nb - 1
            q16, q84 = stats.f.ppf([0.16, 0.84], d1, d2)
            row.update(sd_ratio=sa / sb, sd_ratio_lo=math.sqrt(f / q84),
                       sd_ratio_hi=math.sqrt(f / q16), p_equal=two_sided(f, d1, d2),
                       p_area=two_sided(f / ratio_area, d1, d2))
            t = stats.ttest_ind_from_stats(ma, sa, na, mb, sb, nb, equal_var=False)
            row.update(mean_diff=ma - mb, welch_t=float(t.statistic), p_means=float(t.pvalue))
        out.append(row)
    return out, ratio_area


def plot(table: list[dict[str, float | str]], ratio_area: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [r for k in SHOWN for r in table if r["key"] == k and "sd_ratio" in r]
    fig, ax = plt.subplots(figsize=(6.4, 0.35 * len(shown) + 1.4))
    for y, r in enumerate(shown):
        x, lo, hi = (float(r[k]) for k in ("sd_ratio", "sd_ratio_lo", "sd_ratio_hi"))
        ax.errorbar([x], [y], xerr=[[x - lo], [hi - x]], fmt="o", ms=4, capsize=2, color="C0")
    ax.axvline(1.0, color="k", lw=0.8, label="the same scatter")
    ax.axvline(math.sqrt(ratio_area), color="C3", ls="--", lw=1,
               label=f"1 / sqrt(area): {math.sqrt(ratio_area):g}")
    ax.set_xscale("log")
    ax.set_xticks([0.25, 0.5, 1, 2, 4, 8], ["0.25", "0.5", "1", "2", "4", "8"])
    ax.minorticks_off()
    ax.set_yticks(range(len(shown)), [str(r["key"]) for r in shown], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("scatter between realisations, small footprint / large (68 %)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", help="where chuteflow replicates wrote replicates.csv")
    ap.add_argument("-o", "--output", default=None, help="default: the folder")
    args = ap.parse_args()
    folder = Path(args.folder)
    out = Path(args.output or folder)
    with open(folder / "replicates.csv", newline="") as f:
        table, ratio_area = compare(list(csv.DictReader(f)))
    fields = list(dict.fromkeys(k for r in table for k in r))
    with open(out / "footprint.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(table)
    plot(table, ratio_area, out / "footprint.png")
    print(f"area ratio {ratio_area:g}: 1 / sqrt(area) would make the scatter "
          f"{math.sqrt(ratio_area):g} times smaller")
    for r in (r for k in SHOWN for r in table if r["key"] == k):
        line = (f"{r['key']}: mean {r['mean_small']:.4g} vs {r['mean_large']:.4g}; "
                f"sd {r['sd_small']:.3g} vs {r['sd_large']:.3g} "
                f"(quoted {r['quoted_small']:.3g} vs {r['quoted_large']:.3g})")
        if "sd_ratio" in r:
            line += (f"; sd ratio {r['sd_ratio']:.2f} (68 %: {r['sd_ratio_lo']:.2f}-"
                     f"{r['sd_ratio_hi']:.2f}; p equal {r['p_equal']:.2g}, p 1/sqrt(area) "
                     f"{r['p_area']:.2g}); means differ by {r['mean_diff']:+.3g} "
                     f"(Welch t {r['welch_t']:+.2f}, p {r['p_means']:.2g})")
        print(line)


if __name__ == "__main__":
    main()
