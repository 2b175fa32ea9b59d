"""Fidelity to the paper: the initial belief the paper implies, and the comparison
statistic of our Table 2 against the paper's rows."""

from __future__ import annotations

import numpy as np
import pytest

import igtrack_jax as ig


@pytest.mark.parametrize("group", sorted(ig.GROUPS))
def test_group_presets_carry_identity_P0(group):
    """Every group's initial belief covariance is the 4x4 identity (exactly)."""
    np.testing.assert_array_equal(np.asarray(ig.group_scenario(group).P0), np.eye(4))
