"""Wrong values in a user's tracks CSV and in the evaluation options: every one is reported or
rejected with a message naming the file, line, column or option (``docs/tracks_csv.md``)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prediction import paper_intersection
from prediction.baselines.constant_velocity import ConstantVelocityPredictor
from prediction.errors import DataError, ParameterError
from prediction.evaluation import (
    EvaluationConfig,
    LoadReport,
    evaluate,
    load_generic_csv,
    load_generic_csv_with_report,
    make_track,
)
from prediction.evaluation.datasets import (
    ROW_BAD_POSITION,
    ROW_BAD_TIME,
    ROW_CONFLICT,
    ROW_DUPLICATE,
    ROW_EMPTY_ID,
    ROW_POSITION_RANGE,
    ROW_TIME_RANGE,
    TRACK_SINGLE_SAMPLE,
    TRACK_TOO_SHORT,
)
from prediction.evaluation.runner import DEFAULT_MAX_OFF_MAP_M, select_start_points

HEADER = "track_id,t,x,y"


def _walk(
    track: str = "p1", n: int = 30, *, x0: float = -3.5, y0: float = -18.0, dt: float = 0.1
) -> list[str]:
    """Rows of a pedestrian walking north at 1.2 m/s (on the paper map's south-west sidewalk)."""
    return [f"{track},{dt * k:.3f},{x0:.4f},{y0 + 1.2 * dt * k:.4f}" for k in range(n)]


def _write(tmp_path: Path, name: str, lines: list[str], header: str = HEADER) -> Path:
    p = tmp_path / name
    p.write_text("\n".join([header, *lines]) + "\n")
    return p


# ---------------------------------------------------------------------------- nothing to load
def test_header_only_file_is_an_error_with_a_report(tmp_path):
    p = _write(tmp_path, "header_only.csv", [])
    with pytest.raises(
        DataError,
        match=r"header_only\.csv' has no data rows .*line 1.*nothing "
        r"is left",
    ) as exc:
        load_generic_csv(p)
    assert isinstance(exc.value.report, LoadReport)
    assert exc.value.report.rows_read == 0 and exc.value.report.tracks_kept == 0


def test_empty_file_names_line_1(tmp_path):
    p = tmp_path / "empty.csv"
    p.write_text("")
    with pytest.raises(DataError, match=r"empty\.csv' is empty \(line 1\)"):
        load_generic_csv(p)


def test_single_sample_tracks_leave_nothing(tmp_path):
    p = _write(tmp_path, "singles.csv", ["p1,0.0,0,0", "p2,0.0,1,1", "p3,5.0,2,2"])
    with pytest.raises(
        DataError,
        match=r"singles\.csv': nothing is left to load: 3 of 3 data "
        r"rows kept",
    ) as exc:
        load_generic_csv(p)
    drops = exc.value.report.tracks_dropped(TRACK_SINGLE_SAMPLE)
    assert drops.count == 3 and drops.lines == (2, 3, 4)
    assert drops.track_ids == ("csv/singles/p1", "csv/singles/p2", "csv/singles/p3")
    assert "tracks dropped (single sample): 3" in str(exc.value)


def test_track_shorter_than_one_step_is_dropped_as_too_short(tmp_path):
    p = _write(tmp_path, "short.csv", ["a,0.01,0,0", "a,0.05,0.1,0", *_walk("b")])
    tracks, report = load_generic_csv_with_report(p)
    assert [t.id for t in tracks] == ["csv/short/b"]
    drop = report.tracks_dropped(TRACK_TOO_SHORT)
    assert (drop.count, drop.track_ids, drop.lines) == (1, ("csv/short/a",), (2,))
    assert report.tracks_kept == 1 and report.n_tracks_dropped == 1


# ---------------------------------------------------------------------------- units
def test_times_in_milliseconds_are_an_error(tmp_path):
    rows = [f"p1,{100 * k},{0.12 * k:.2f},0" for k in range(30)]
    p = _write(tmp_path, "millis.csv", rows)
    with pytest.raises(
        DataError,
        match=r"millis\.csv' lines 2 and 3 \(t = 0 then 100\): times "
        r"look like milliseconds \(median step 100\.0\); the t "
        r"column must be in seconds",
    ) as exc:
        load_generic_csv(p)
    assert exc.value.report.rows_read == 30


def test_whole_second_times_at_1_hz_are_not_milliseconds(tmp_path):
    p = _write(tmp_path, "one_hz.csv", [f"p1,{k},{1.2 * k:.1f},0" for k in range(10)])
    (track,) = load_generic_csv(p)
    assert track.duration == pytest.approx(9.0) and track.speed[-1] == pytest.approx(1.2)


def test_sparse_fractional_times_hint_at_the_units(tmp_path):
    p = _write(tmp_path, "sparse.csv", [f"p1,{2.5 * k},{k},0" for k in range(10)])
    with pytest.raises(
        DataError,
        match=r"sparse\.csv': nothing is left.*median step between "
        r"samples, 2\.5 s, is above max_gap = 1 s",
    ):
        load_generic_csv(p)


# ---------------------------------------------------------------------------- dropped rows
def test_duplicate_timestamp_with_different_positions_drops_both(tmp_path):
    rows = _walk("p1", 20)
    rows.insert(6, "p1,0.500,9.0,9.0")  # line 8: a second sample at t = 0.5 (line 7)
    p = _write(tmp_path, "conflict.csv", rows)
    (track,), report = load_generic_csv_with_report(p)
    drop = report.rows_dropped(ROW_CONFLICT)
    assert (drop.count, drop.lines) == (2, (7, 8))
    # the track is interpolated through t = 0.5 from its neighbours
    k = int(np.argmin(np.abs(track.t - 0.5)))
    np.testing.assert_allclose(track.xy[k], [-3.5, -18.0 + 0.6], atol=1e-9)
    assert report.rows_kept == 19


def test_duplicate_identical_row_is_dropped_quietly_but_counted(tmp_path):
    rows = _walk("p1", 20)
    rows.append(rows[4])  # line 22 repeats line 6
    p = _write(tmp_path, "dupe.csv", rows)
    (track,), report = load_generic_csv_with_report(p)
    drop = report.rows_dropped(ROW_DUPLICATE)
    assert (drop.count, drop.lines) == (1, (22,))
    assert len(track) == 20 and report.rows_kept == 20 and report.rows_read == 21


def test_nan_inf_and_empty_times_are_dropped_with_their_lines(tmp_path):
    rows = _walk("p1", 20)
    rows[3] = "p1,nan,-3.5,-17.6"
    rows[5] = "p1,inf,-3.5,-17.4"
    rows[7] = "p1,,-3.5,-17.2"
    p = _write(tmp_path, "bad_times.csv", rows)
    (track,), report = load_generic_csv_with_report(p)
    drop = report.rows_dropped(ROW_BAD_TIME)
    assert (drop.count, drop.lines) == (3, (5, 7, 9))
    assert np.isfinite(track.t).all() and track.duration == pytest.approx(1.9)


def test_nan_position_is_a_dropped_row_not_an_abort(tmp_path):
    rows = _walk("p1", 30)
    rows[10] = "p1,1.000,NaN,-16.8"
    rows[12] = "p1,1.200,-3.5,-inf"
    rows[14] = "p1,1.400,-3.5,"
    p = _write(tmp_path, "nan_pos.csv", rows)
    tracks, report = load_generic_csv_with_report(p)
    drop = report.rows_dropped(ROW_BAD_POSITION)
    assert (drop.count, drop.lines) == (3, (12, 14, 16))
    assert np.isfinite(tracks[0].xy).all() and np.isfinite(tracks[0].speed).all()
    res = evaluate(
        tracks,
        {"cv": ConstantVelocityPredictor(0.1)},
        graph=paper_intersection(),
        config=EvaluationConfig(horizons_s=(1.0,), stride_s=0.5),
        progress=False,
    )
    assert res.select(predictor="cv")[0]["mean_euclidean"] < 1e-6


def test_out_of_range_values_and_empty_ids_are_dropped(tmp_path):
    rows = _walk("p1", 20) + ["p1,1e12,-3.5,-10", "p1,0.05,1e12,-10", " ,0.3,-3.5,-10"]
    p = _write(tmp_path, "ranges.csv", rows)
    _, report = load_generic_csv_with_report(p)
    assert report.rows_dropped(ROW_TIME_RANGE).lines == (22,)
    assert report.rows_dropped(ROW_POSITION_RANGE).lines == (23,)
    assert report.rows_dropped(ROW_EMPTY_ID).lines == (24,)
    assert report.rows_read == report.rows_kept + report.n_rows_dropped == 23


def test_report_summary_lists_reasons_lines_and_counts(tmp_path):
    rows = _walk("p1", 40)
    for k in range(12):
        rows[2 + 3 * k] = rows[2 + 3 * k].split(",")[0] + ",nan,0,0"
    rows += ["", "q,0,0,0"]
    p = _write(tmp_path, "summary.csv", rows)
    tracks, report = load_generic_csv_with_report(p)
    text = report.summary()
    assert text.splitlines()[0] == (
        "summary.csv: 41 data rows read, 29 kept, 12 dropped; 1 tracks kept, 1 dropped; 1 blank lines skipped"
    )
    assert (
        "rows dropped (NaN, inf or empty time): 12, lines 4, 7, 10, 13, 16, 19, 22, 25, 28, 31 and 2 more"
    ) in text
    assert "tracks dropped (single sample): 1, csv/summary/q (line 43)" in text
    assert len(report.rows_dropped(ROW_BAD_TIME).lines) == 10
    assert json.loads(json.dumps(report.as_dict()))["rows_kept"] == 29


def test_gaps_above_max_gap_split_and_are_counted(tmp_path):
    rows = _walk("p1", 20) + [f"p1,{5 + 0.1 * k:.2f},-3.5,{-10 + 0.12 * k:.3f}" for k in range(20)]
    p = _write(tmp_path, "gap.csv", rows)
    tracks, report = load_generic_csv_with_report(p)
    assert [t.id for t in tracks] == ["csv/gap/p1#1", "csv/gap/p1#2"]
    assert report.gaps_split == 1 and "1 time gaps above max_gap = 1 s" in report.summary()


def test_backward_compatible_tracks_and_clips(tmp_path):
    rows = [r + ",c1" for r in _walk("p1")] + [r + ",c0" for r in _walk("p2", x0=3.5)]
    p = _write(tmp_path, "clips.csv", rows, header="track_id,t,x,y,clip")
    plain = load_generic_csv(p)
    with_report, report = load_generic_csv_with_report(p)
    assert [t.id for t in plain] == [t.id for t in with_report] == ["csv/c0/p2", "csv/c1/p1"]
    for a, b in zip(plain, with_report, strict=True):
        np.testing.assert_array_equal(a.xy, b.xy)
    assert report.row_drops == () and report.track_drops == () and report.tracks_kept == 2


# ---------------------------------------------------------------------------- malformed files
def test_non_numeric_cell_names_file_line_and_column(tmp_path):
    rows = _walk("p1", 10)
    rows[4] = "p1,0.4,abc,-17.5"
    rows[6] = "p1,zero,-3.5,-17.3"
    p = _write(tmp_path, "words.csv", rows)
    with pytest.raises(
        DataError,
        match=r"words\.csv' line 6 column 'x': expected a number "
        r"\(position \[m\]\), got 'abc'; 1 more cells are not "
        r"numbers",
    ):
        load_generic_csv(p)


def test_short_row_names_the_line(tmp_path):
    p = _write(tmp_path, "ragged.csv", ["p1,0.0,0,0,a", "p1,0.1,0"], header="track_id,t,x,y,clip")
    with pytest.raises(DataError, match=r"ragged\.csv' line 3: expected at least 5 cells.*got 3"):
        load_generic_csv(p)


def test_missing_and_repeated_columns_name_the_header_line(tmp_path):
    p = _write(tmp_path, "cols.csv", ["1,0,0"], header="track_id,time,x,y")
    with pytest.raises(DataError, match=r"cols\.csv' line 1 \(header\) lacks the columns \['t'\]"):
        load_generic_csv(p)
    q = _write(tmp_path, "twice.csv", ["1,0,0,0,1"], header="track_id,t,x,y,t")
    with pytest.raises(
        DataError,
        match=r"twice\.csv' line 1 \(header\) names the columns "
        r"\['t'\] more than once",
    ):
        load_generic_csv(q)


def test_binary_file_names_the_line(tmp_path):
    p = tmp_path / "sheet.csv"
    p.write_bytes(b"track_id,t,x,y\np1,0,0,0\n\xff\xfe\x00binary")
    with pytest.raises(DataError, match=r"sheet\.csv' line 3: expected UTF-8 text"):
        load_generic_csv(p)


def test_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes(("\ufeff" + "\n".join([HEADER, *_walk()]) + "\n").encode("utf-8"))
    (track,) = load_generic_csv(p)
    assert len(track) == 30


@pytest.mark.parametrize(
    ("option", "value"),
    [("ts", 0.0), ("velocity_window", -1.0), ("max_gap", math.nan), ("max_gap", math.inf)],
)
def test_loader_options_are_checked(tmp_path, option, value):
    p = _write(tmp_path, "ok.csv", _walk())
    with pytest.raises(ParameterError, match=rf"^{option} must be finite and > 0"):
        load_generic_csv(p, **{option: value})


# ---------------------------------------------------------------------------- runner options
def _tracks(n: int = 3, seconds: float = 8.0, x0: float = -3.5) -> list:
    t = np.arange(0.0, seconds, 0.1)
    return [
        make_track(f"s/{i}", t, np.column_stack([np.full_like(t, x0 + 0.1 * i), -18.0 + 1.2 * t]))
        for i in range(n)
    ]


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("stride_s", 0.0),
        ("stride_s", -1.0),
        ("stride_s", math.nan),
        ("stride_s", math.inf),
        ("horizons_s", (0.0,)),
        ("horizons_s", (-1.0,)),
        ("horizons_s", (math.nan,)),
        ("horizons_s", (1.0, math.inf)),
        ("ts", 0.0),
        ("min_history_s", -0.1),
        ("history_s", math.nan),
        ("max_off_map_m", 0.0),
        ("max_off_map_m", math.nan),
        ("confidence", 1.0),
        ("max_branches", 0),
        ("chunk", 2.5),
    ],
)
def test_evaluation_options_are_checked(option, value):
    with pytest.raises(ParameterError, match=rf"^{option} must"):
        EvaluationConfig(**{option: value})


def test_stride_below_ts_and_empty_horizons_are_rejected():
    with pytest.raises(ParameterError, match=r"^stride_s must be at least ts = 0.1 s.*got 0.04"):
        EvaluationConfig(stride_s=0.04)
    with pytest.raises(ParameterError, match=r"^horizons_s must list at least one horizon"):
        EvaluationConfig(horizons_s=())
    with pytest.raises(
        ParameterError,
        match=r"^max_start_points\['rl'\] must be an integer >= 1, "
        r"got 0",
    ):
        EvaluationConfig(max_start_points={"rl": 0})


def test_horizon_beyond_every_track_names_horizon_and_longest_duration():
    cfg = EvaluationConfig(horizons_s=(20.0,))
    with pytest.raises(
        DataError,
        match=r"no start point to score: the shortest horizon 20 s after "
        r"min_history_s = 0.4 s.*'s/0', lasts 7.90 s",
    ):
        evaluate(_tracks(), {"cv": ConstantVelocityPredictor(0.1)}, config=cfg, progress=False)


def test_one_start_point_at_every_horizon_is_nothing_to_score():
    (track,) = _tracks(1, seconds=1.5)
    cfg = EvaluationConfig(horizons_s=(1.0,), stride_s=5.0)
    with pytest.raises(
        DataError,
        match=r"fewer than 2 of the 1 start points have a sample at any "
        r"horizon",
    ):
        evaluate([track], {"cv": ConstantVelocityPredictor(0.1)}, config=cfg, progress=False)


def test_unscored_horizons_are_reported():
    cfg = EvaluationConfig(horizons_s=(1.0, 9.0), stride_s=1.0)
    res = evaluate(_tracks(), {"cv": ConstantVelocityPredictor(0.1)}, config=cfg, progress=False)
    assert res.start_report.unscored_horizons_s == (9.0,)
    assert {r["horizon_s"] for r in res.rows} == {1.0}


def test_no_tracks_no_predictors_and_non_finite_tracks_are_rejected():
    cv = {"cv": ConstantVelocityPredictor(0.1)}
    with pytest.raises(DataError, match="no track to evaluate"):
        evaluate([], cv, progress=False)
    with pytest.raises(ParameterError, match="predictors must hold at least one"):
        evaluate(_tracks(), {}, progress=False)
    tr = _tracks(1)[0]
    tr.xy[12, 1] = np.nan
    with pytest.raises(DataError, match=r"track 's/0' sample 12 \(t = 1.2 s\) has a non-finite"):
        evaluate([tr], cv, progress=False)


def test_sampling_of_every_track_is_checked():
    t = np.arange(0.0, 8.0, 0.2)
    odd = make_track("odd", t, np.column_stack([t, t]), ts=0.2)
    with pytest.raises(ParameterError, match=r"sampled at 0.2.*track 'odd'"):
        evaluate([*_tracks(), odd], {"cv": ConstantVelocityPredictor(0.1)}, progress=False)


# ---------------------------------------------------------------------------- off-map policy
def test_far_off_map_track_is_excluded_and_reported():
    g = paper_intersection()
    near = _tracks(2)
    far = _tracks(1, x0=1e7)[0]
    far = make_track("far", far.t, far.xy + [0.0, 1e7])
    cfg = EvaluationConfig(horizons_s=(1.0,), stride_s=1.0)
    res = evaluate([*near, far], {"cv": ConstantVelocityPredictor(0.1)}, graph=g, config=cfg, progress=False)
    rep = res.start_report
    n_near = len(select_start_points(near, cfg, g)[0])
    assert rep.far_tracks == ("far",) and rep.n_far_tracks == 1
    assert rep.n_far_off_map == res.n_start_points - n_near == n_near // 2
    assert res.select(predictor="cv")[0]["n"] == n_near and rep.n_scored == n_near
    assert "every start point of 1 tracks (far)" in rep.summary()
    # without the limit it is snapped and scored (the former behaviour)
    snapped = evaluate(
        [*near, far],
        {"cv": ConstantVelocityPredictor(0.1)},
        graph=g,
        config=EvaluationConfig(horizons_s=(1.0,), stride_s=1.0, max_off_map_m=None),
        progress=False,
    )
    assert snapped.select(predictor="cv")[0]["n"] == res.n_start_points
    assert snapped.start_report.n_far_off_map == 0


def test_every_track_far_off_the_map_is_an_error_naming_the_limit(tmp_path):
    rows = _walk("p1", 40, x0=1e7, y0=1e7) + _walk("p2", 40, x0=1e7, y0=1e7 + 5)
    p = _write(tmp_path, "elsewhere.csv", rows)
    tracks = load_generic_csv(p)
    cfg = EvaluationConfig(horizons_s=(1.0,))
    with pytest.raises(
        DataError,
        match=r"all 12 start points of 2 tracks lie farther than "
        r"max_off_map_m = 10 m from every strip of map "
        r"'paper_intersection' \(nearest: 1\.414e\+07 m",
    ):
        evaluate(
            tracks,
            {"cv": ConstantVelocityPredictor(0.1)},
            graph=paper_intersection(),
            config=cfg,
            progress=False,
        )


def test_off_map_within_the_limit_is_still_scored_and_counted():
    g = paper_intersection()
    t = np.arange(0, 6.0, 0.1)
    off = make_track("off", t, np.column_stack([np.full_like(t, -12.0), -15 + 1.2 * t]))
    cfg = EvaluationConfig(horizons_s=(1.0,), stride_s=1.0)
    res = evaluate(
        [*_tracks(1), off], {"cv": ConstantVelocityPredictor(0.1)}, graph=g, config=cfg, progress=False
    )
    assert DEFAULT_MAX_OFF_MAP_M == 10.0
    assert res.start_report.n_far_off_map == 0 and res.n_off_map == 5
    assert res.select(predictor="cv")[0]["n"] == res.n_start_points == 12


def test_off_map_skip_with_every_start_off_the_map_is_an_error():
    g = paper_intersection()
    t = np.arange(0, 6.0, 0.1)
    off = make_track("off", t, np.column_stack([np.full_like(t, -12.0), -15 + 1.2 * t]))
    cfg = EvaluationConfig(horizons_s=(1.0,), stride_s=1.0, off_map="skip")
    with pytest.raises(
        DataError,
        match=r"all 5 start points within max_off_map_m are off the map "
        r"and off_map='skip'",
    ):
        evaluate([off], {"cv": ConstantVelocityPredictor(0.1)}, graph=g, config=cfg, progress=False)


def test_results_json_carries_the_start_point_report(tmp_path):
    res = evaluate(
        _tracks(),
        {"cv": ConstantVelocityPredictor(0.1)},
        graph=paper_intersection(),
        config=EvaluationConfig(horizons_s=(1.0,)),
        progress=False,
    )
    data = json.loads(res.write_json(tmp_path / "r.json").read_text())
    assert data["start_points"]["n_scored"] == res.n_start_points == 42
    assert data["config"]["max_off_map_m"] == 10.0


# ---------------------------------------------------------------------------- property test
_SPECIAL = [
    "nan",
    "NaN",
    "inf",
    "-inf",
    "",
    " ",
    "1e400",
    "-1e400",
    "1e300",
    "1e12",
    "1e7",
    "abc",
    "0x10",
    "1_0",
    '"2"',
    " 3.5 ",
    "-0",
    "1e-320",
]
_CELL = st.one_of(
    st.sampled_from(_SPECIAL),
    st.floats(-1e4, 1e4, allow_nan=False).map(lambda v: f"{v:.3f}"),
    st.integers(-(10**12), 10**12).map(str),
    st.integers(0, 60).map(lambda k: f"{0.1 * k:.1f}"),
    st.text(alphabet=st.characters(codec="utf-8"), max_size=4),
)
_COLUMNS = ["track_id", "t", "x", "y", "clip", "note"]
_HEADER = st.one_of(
    st.permutations(_COLUMNS), st.permutations(_COLUMNS[:4]), st.lists(st.sampled_from(_COLUMNS), max_size=6)
)
_GOOD = {
    "track_id": st.sampled_from(["p1", "p2", "3"]),
    "t": st.integers(0, 60).map(lambda k: f"{0.1 * k:.1f}"),
    "x": st.floats(-50, 50, allow_nan=False).map(lambda v: f"{v:.3f}"),
    "y": st.floats(-50, 50, allow_nan=False).map(lambda v: f"{v:.3f}"),
    "clip": st.sampled_from(["a", "b"]),
    "note": st.text(max_size=3),
}
_BAD = {"track_id": st.sampled_from(["", " ", '"p 1"']), "clip": st.sampled_from(["", "é"])}


@st.composite
def _csv_text(draw) -> str:
    """CSV text with a random header and rows of cells that are malformed with a random rate."""
    header = draw(_HEADER)
    noise = draw(st.sampled_from([0, 10, 50, 300]))  # per mille of malformed cells and rows
    rows = []
    for _ in range(draw(st.integers(0, 40))):
        cells = [draw(_BAD.get(c, _CELL) if draw(st.integers(0, 999)) < noise else _GOOD[c]) for c in header]
        if draw(st.integers(0, 999)) < noise:
            cells = cells[: draw(st.integers(0, len(cells) + 1))]
        rows.append(",".join(cells))
    newline = draw(st.sampled_from(["\n", "\r\n"]))
    return newline.join([",".join(header), *rows]) + draw(st.sampled_from(["", newline]))


def _folder_hash(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(folder.rglob("*")):
        h.update(str(f.relative_to(folder)).encode())
        h.update(f.read_bytes() if f.is_file() else b"dir")
    return h.hexdigest()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=_csv_text())
def test_malformed_csv_raises_data_error_or_gives_finite_tracks(tmp_path, text):
    p = tmp_path / "random.csv"
    p.write_bytes(text.encode("utf-8"))
    before = _folder_hash(tmp_path)
    tracks, report, error = [], None, None
    try:
        tracks, report = load_generic_csv_with_report(p)
    except DataError as exc:
        error = exc
    assert _folder_hash(tmp_path) == before
    assert (error is None) == (len(tracks) > 0)
    assert error is None or "random.csv" in str(error)
    assert all(np.isfinite(a).all() for tr in tracks for a in (tr.t, tr.xy, tr.speed, tr.heading))
    assert error is not None or (
        report.rows_read == report.rows_kept + report.n_rows_dropped and report.tracks_kept == len(tracks)
    )
