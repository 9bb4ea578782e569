"""The warm start's census difference (``warm._changes``) against the dict comprehension it
replaced: every key whose value changed or is new, every key gone with the retraction value,
in key order."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coalform.algorithms.service_flow.warm import _changes, _dict_arrays

_key = st.tuples(st.integers(0, 4), st.integers(-1, 6))
_val = st.tuples(st.integers(0, 3), st.sampled_from([-1.0, 0.5, 2.0]), st.booleans())
_table = st.dictionaries(_key, _val, max_size=12)


@settings(max_examples=200, deadline=None)
@given(_table, _table)
def test_changes_are_the_dict_difference(old: dict, new: dict) -> None:  # type: ignore[type-arg]
    retract = (0, -1.0, False)
    want = sorted(
        [(k, v) for k, v in new.items() if old.get(k) != v]
        + [(k, retract) for k in old if k not in new]
    )
    ok, ov = _dict_arrays(old, 2, 3)
    nk, nv = _dict_arrays(new, 2, 3)
    keys, vals = _changes(ok, ov, nk, nv, retract)
    got = [
        ((int(a), int(b)), (int(c), float(u), bool(v)))
        for (a, b), (c, u, v) in zip(keys.tolist(), vals.tolist(), strict=True)
    ]
    assert got == want
    assert keys.dtype == np.int64 and keys.shape == (len(want), 2)
