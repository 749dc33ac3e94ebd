"""Hypothesis strategies for scenes in the space."""

import numpy as np
from hypothesis import strategies as st

from innon.space.rotations import quat_to_matrix
from innon.space.se3 import make_pose


def rotations(n: int):
    return st.lists(
        st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
            lambda q: np.linalg.norm(q) > 0.1
        ),
        min_size=n,
        max_size=n,
    ).map(lambda qs: quat_to_matrix(np.array(qs)))


def poses(n: int, scale: float = 2.0):
    return st.tuples(
        rotations(n),
        st.lists(st.floats(-scale, scale, allow_nan=False), min_size=3 * n, max_size=3 * n),
    ).map(lambda rp: make_pose(rp[0], np.array(rp[1]).reshape(n, 3)))


seeds = st.integers(0, 2**31 - 1)
