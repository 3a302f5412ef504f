"""Samplers that run inside a simulation (SPEC §6): profiles and stress, contact lifetimes,
clusters and fabric. ``deposits`` holds what one grain or pair adds to the bins; the backends
run the loops."""

from .contacts import FABRIC_COMPONENTS, ContactClusters, ContactFabric, ContactLifetimes
from .profiles import (
    PROFILE_COLUMNS,
    PROFILE_UNITS,
    ProfileSampler,
    profile_table,
    read_profiles,
)

__all__ = [
    "FABRIC_COMPONENTS",
    "PROFILE_COLUMNS",
    "PROFILE_UNITS",
    "ContactClusters",
    "ContactFabric",
    "ContactLifetimes",
    "ProfileSampler",
    "profile_table",
    "read_profiles",
]
