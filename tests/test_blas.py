"""numpy's BLAS runs on one thread inside a localize call, and only there."""

from __future__ import annotations

from pathlib import Path

from threadpoolctl import threadpool_info, threadpool_limits

from splatloc_rt.blas import one_thread


def _blas_threads() -> list[int]:
    """Threads of numpy's own BLAS (its wheel ships it in numpy.libs or .dylibs;
    the test process loads scipy's and torch's as well)."""
    return [
        i["num_threads"]
        for i in threadpool_info()
        if i["user_api"] == "blas" and "numpy" in Path(i["filepath"]).parent.as_posix()
    ]


def test_one_thread_inside_and_the_callers_setting_after():
    with threadpool_limits(limits=2, user_api="blas"):
        assert _blas_threads() and set(_blas_threads()) == {2}
        with one_thread():
            assert set(_blas_threads()) == {1}
        assert set(_blas_threads()) == {2}


def test_localize_matches_on_one_blas_thread(monkeypatch, loc, e2e_scene):
    import splatloc_rt.localizer as localizer

    seen: list[list[int]] = []
    match = localizer.match_descriptors

    def spy(*args, **kwargs):
        seen.append(_blas_threads())
        return match(*args, **kwargs)

    monkeypatch.setattr(localizer, "match_descriptors", spy)
    f = e2e_scene.train[0]
    with threadpool_limits(limits=2, user_api="blas"):
        assert loc.localize(f.rgb, f.camera).success
        assert set(_blas_threads()) == {2}
    assert seen and all(set(s) == {1} for s in seen)
