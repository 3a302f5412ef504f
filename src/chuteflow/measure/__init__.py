"""Samplers that run inside a simulation (SPEC §6): profiles, stress and the contacts' fabric,
contact lifetimes and clusters. ``deposits`` holds what one grain or pair adds to the bins;
the backends run the loops."""

from .contacts import ContactClusters, ContactLifetimes
from .profiles import (
    FABRIC_COLUMNS,
    PROFILE_COLUMNS,
    PROFILE_UNITS,
    ProfileSampler,
    profile_table,
    read_profiles,
)

__all__ = [
    "FABRIC_COLUMNS",
    "PROFILE_COLUMNS",
    "PROFILE_UNITS",
    "ContactClusters",
    "ContactLifetimes",
    "ProfileSampler",
    "profile_table",
    "read_profiles",
]
