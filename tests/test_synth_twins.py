"""``splatloc-synth --twins``: repeated furniture and posters in different rooms."""

import numpy as np
import pytest

from splatloc_train.synth.generate import build


def _mapping_keys(s, rooms):
    m = s.materials
    keys = {}
    for q in np.flatnonzero(np.isin(m.room, rooms) & (m.source[:, 0] >= 0)):
        key = (int(m.source[q, 0]), *np.round(m.uv_to_px[q, 0].ravel(), 6))
        keys.setdefault(key, set()).add(int(m.room[q]))
    return keys


def test_twins_copy_the_first_rooms_objects_into_the_others():
    tw = build("apartment", 2, with_coverage=False, twins=True)
    s = tw.scene
    assert tw.meta["twins"] is True and s.summary["twins"] > 3
    shared = [k for k, rooms in _mapping_keys(s, [0, 1, 2]).items() if len(rooms) > 1]
    assert len(shared) >= 5  # the same textured surfaces in two rooms or more
    # the copies are a room apart, the same shape
    m = s.materials
    q0 = [q for q in range(len(m.room)) if m.room[q] == 0 and m.source[q, 0] >= 0]
    key = lambda q: (int(m.source[q, 0]), *np.round(m.uv_to_px[q, 0].ravel(), 6))  # noqa: E731
    by_key = {key(q): q for q in q0}
    gaps = []
    for q in range(len(m.room)):
        if m.room[q] > 0 and m.source[q, 0] >= 0 and key(q) in by_key:
            d = s.quads[q] - s.quads[by_key[key(q)]]
            gaps.append(d[0, 0])
            # row 0 is the corner, the others are edges and the normal
            assert np.allclose(d[0, 1:], 0) and np.allclose(d[1:], 0)
    assert min(gaps) > 3.0
    # paths stay collision-free with the copied furniture
    T = tw.splits["train"].T_wc
    assert s.plan.clearance(T[:, :2, 3]).min() >= 0.3
    # without twins the same seed shares no surface between rooms
    plain = build("apartment", 2, with_coverage=False)
    assert "twins" not in plain.scene.summary and plain.meta["twins"] is False
    assert all(len(r) == 1 for r in _mapping_keys(plain.scene, [0, 1, 2]).values())


def test_twins_need_several_rooms():
    with pytest.raises(ValueError, match="twins needs a preset with several rooms"):
        build("room", 0, with_coverage=False, twins=True)
