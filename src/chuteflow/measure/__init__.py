"""Samplers that run inside a simulation (SPEC §6): profiles and stress, contact lifetimes and
clusters. ``deposits`` holds what one grain or pair adds to the bins; the backends run the loops."""

from .contacts import ContactClusters, ContactLifetimes
from .profiles import (
    PROFILE_COLUMNS,
    PROFILE_UNITS,
    ProfileSampler,
    profile_table,
    read_profiles,
)

__all__ = [
    "PROFILE_COLUMNS",
    "PROFILE_UNITS",
    "ContactClusters",
    "ContactLifetimes",
    "ProfileSampler",
    "profile_table",
    "read_profiles",
]
