"""The paper's analysis (SPEC §7) on time-averaged profiles, in analysis objects (freud's
manner: parameters in the constructor, ``compute(...)``, results, ``to_dict()``, ``plot(ax)``):

- ``regime``: the regime from the KE series, the judge of a running flow, the end-of-run
  rule, the approach to steady flow;
- ``profiles``: time-averaged profiles and the free surface;
- ``plug``: the plug, eq. 11, its density and history, the errors from blocks and windows;
- ``fits``: Bagnold and modified-Bagnold fits, Omega, the momentum balance, the stress
  rheology;
- ``contacts``: contact survival, by height, orientation and fabric;
- ``base``: what they share.

All lengths in d, times in tau, velocities in sqrt(g d), stresses in m g / d^2. Heights ``z`` in a
:class:`Profile` are measured from the top of the base (the bottom of the flowing layer)."""

from .base import (
    MAXFEV,
    Analysis,
    jackknife_se,
    linear_fit,
    scatter_over,
)
from .contacts import (
    ContactOrientation,
    ContactSurvival,
    FabricProfile,
    SurvivalByHeight,
    time_blocks,
)
from .fits import (
    OMEGA_BOUND_CAP,
    OMEGA_HEIGHTS,
    BagnoldFit,
    DilatancyLaw,
    FrictionLaw,
    ModifiedBagnoldFit,
    OmegaRatio,
    StressFit,
    StressRheology,
    bagnold_velocity,
    cohesion_number,
    flowing_thickness,
    kappa_resolved,
    linear_share,
    modified_bagnold_rate,
    modified_bagnold_velocity,
    momentum_balance,
)
from .plug import (
    JackknifeErrors,
    PlugDensity,
    PlugFinder,
    PlugHistory,
    WindowScatter,
    plug_eq11,
    shear_plug_thickness,
)
from .profiles import (
    CONTACT_STRESS,
    STRESS_PARTS,
    Profile,
    average_windows,
    free_surface,
)
from .regime import (
    APPROACH_BLOCK,
    APPROACH_CHECKS,
    APPROACH_SPANS,
    END_RULE,
    NO_FLOW_KE,
    RUNAWAY_RULE,
    RUNAWAY_SPAN,
    TREND_BLOCKS,
    ApproachFit,
    Regime,
    UntilVerdict,
    approach_verdict,
    autocorrelation,
    block_means,
    integrated_time,
    judge_as_it_runs,
    judge_until,
    ke_trend,
    mean_with_error,
    runaway,
)

__all__ = [
    "APPROACH_BLOCK",
    "APPROACH_CHECKS",
    "APPROACH_SPANS",
    "Analysis",
    "ApproachFit",
    "BagnoldFit",
    "CONTACT_STRESS",
    "ContactOrientation",
    "ContactSurvival",
    "DilatancyLaw",
    "END_RULE",
    "FabricProfile",
    "FrictionLaw",
    "JackknifeErrors",
    "MAXFEV",
    "ModifiedBagnoldFit",
    "NO_FLOW_KE",
    "OMEGA_BOUND_CAP",
    "OMEGA_HEIGHTS",
    "OmegaRatio",
    "PlugDensity",
    "PlugFinder",
    "PlugHistory",
    "Profile",
    "RUNAWAY_RULE",
    "RUNAWAY_SPAN",
    "Regime",
    "STRESS_PARTS",
    "StressFit",
    "StressRheology",
    "SurvivalByHeight",
    "TREND_BLOCKS",
    "UntilVerdict",
    "WindowScatter",
    "approach_verdict",
    "autocorrelation",
    "average_windows",
    "bagnold_velocity",
    "block_means",
    "cohesion_number",
    "flowing_thickness",
    "free_surface",
    "integrated_time",
    "jackknife_se",
    "scatter_over",
    "judge_as_it_runs",
    "judge_until",
    "kappa_resolved",
    "ke_trend",
    "linear_fit",
    "linear_share",
    "mean_with_error",
    "modified_bagnold_rate",
    "modified_bagnold_velocity",
    "momentum_balance",
    "plug_eq11",
    "runaway",
    "shear_plug_thickness",
    "time_blocks",
]
