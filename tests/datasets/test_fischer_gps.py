"""The published GPS reader and matching of Brisbane-Event-VPR's public code."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth.fischer_gps import (
    FischerFixes,
    fischer_ground_truth,
    match_fixes,
    parse_fischer_gps,
    read_fischer_gps,
)
from evpr_dataset.groundtruth.table import read_ground_truth, write_ground_truth

SHARED_LOG = Path(__file__).resolve().parents[2] / ".." / "shared" / "event_data" / "nmea" \
    / "gpsd_haicom-305N.log"


# -- an independent reader of the published rules, written plainly (no pynmea2) -------------

def _checksum_ok(line: str) -> bool:
    body, _, given = line[1:].partition("*")
    if not given:
        return True
    value = functools.reduce(lambda a, c: a ^ ord(c), body, 0)
    try:
        return int(given.strip()[:2], 16) == value
    except ValueError:
        return False


def _degrees(text: str, hemisphere: str) -> float:
    if not text:
        return 0.0
    dot = text.index(".") if "." in text else len(text)
    value = float(text[: dot - 2]) + float(text[dot - 2 :]) / 60
    return -value if hemisphere in ("S", "W") else value


def _plain_reader(text: str) -> tuple[list[float], list[float], list[int]]:
    """lat, lon, whole seconds from the first kept fix, by the published rules."""
    where = {"RMC": (1, 3), "GGA": (1, 2), "GLL": (5, 1)}  # time field, latitude field
    lats: list[float] = []
    lons: list[float] = []
    secs: list[int] = []
    last_lat = last_lon = None
    for line in text.splitlines():
        line = line.strip()
        if not line.startswith("$") or not _checksum_ok(line):
            continue
        fields = line[1:].split("*")[0].split(",")
        kind = fields[0][-3:]
        if kind in ("GSV", "VTG", "GSA") or kind not in where:
            continue
        t_field, p_field = where[kind]
        stamp = fields[t_field]
        if len(stamp) < 6:
            continue
        lat = _degrees(fields[p_field], fields[p_field + 1])
        lon = _degrees(fields[p_field + 2], fields[p_field + 3])
        if lat == 0 or lon == 0:
            continue
        if last_lat is not None and last_lon is not None:
            if lat == last_lat or lon == last_lon:
                continue
            if math.sqrt((lat - last_lat) ** 2 + (lon - last_lon) ** 2) <= 1e-4:
                continue
        last_lat, last_lon = lat, lon
        lats.append(lat)
        lons.append(lon)
        secs.append(int(stamp[0:2]) * 3600 + int(stamp[2:4]) * 60 + int(stamp[4:6]))
    return lats, lons, [s - secs[0] for s in secs]


def _plain_matches(ref: tuple[list[float], list[float]],
                   qry: tuple[list[float], list[float]]) -> list[int]:
    out: list[int] = []
    n = len(ref[0])
    for i in range(len(qry[0])):
        lo, hi = (0, max(1, n // 4)) if i < 6 else (out[i - 5], n)
        best, best_d = lo, float("inf")
        for j in range(lo, hi):
            d = math.sqrt((ref[0][j] - qry[0][i]) ** 2 + (ref[1][j] - qry[1][i]) ** 2)
            if d < best_d:
                best, best_d = j, d
        out.append(best)
    return out


# -- synthetic logs ---------------------------------------------------------------------------

def _sentence(body: str) -> str:
    return f"${body}*{functools.reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


def _dm(value: float, lat: bool) -> tuple[str, str]:
    hemi = ("N" if value >= 0 else "S") if lat else ("E" if value >= 0 else "W")
    v = abs(value)
    deg = int(v)
    minutes = (v - deg) * 60
    return (f"{deg:02d}{minutes:07.4f}" if lat else f"{deg:03d}{minutes:07.4f}"), hemi


def _rmc(t: str, lat: float, lon: float, status: str = "A") -> str:
    la, ns = _dm(lat, True)
    lo, ew = _dm(lon, False)
    return _sentence(f"GPRMC,{t},{status},{la},{ns},{lo},{ew},0.0,0.0,210420,,,A")


def _gga(t: str, lat: float, lon: float) -> str:
    la, ns = _dm(lat, True)
    lo, ew = _dm(lon, False)
    return _sentence(f"GPGGA,{t},{la},{ns},{lo},{ew},1,08,1.0,20.0,M,40.0,M,,")


LAT0, LON0 = -27.47, 153.02


def test_the_shared_log_equals_an_independent_reader() -> None:
    if not SHARED_LOG.is_file():
        pytest.skip("../shared (the shared NMEA log) is absent")
    text = SHARED_LOG.read_text(encoding="ascii", errors="replace")
    fixes = read_fischer_gps(SHARED_LOG)
    lats, lons, secs = _plain_reader(text)
    assert len(fixes) == len(lats) >= 1
    np.testing.assert_array_equal(fixes.lat, lats)
    np.testing.assert_array_equal(fixes.lon, lons)
    np.testing.assert_array_equal(fixes.t_s, secs)
    assert fixes.skipped is not None and fixes.skipped["GSV"] > 0


def test_a_longer_synthetic_log_equals_the_independent_reader_and_matcher() -> None:
    rng = np.random.default_rng(3)
    lines = []
    lat, lon = LAT0, LON0
    for k in range(120):
        lat += rng.choice([0.0, 3e-5, 2e-4]) * rng.choice([-1, 1])
        lon += rng.choice([0.0, 5e-5, 1.5e-4])
        t = f"{9 + (k * 7) // 3600:02d}{((k * 7) // 60) % 60:02d}{(k * 7) % 60:02d}.{k % 10}00"
        lines += [_rmc(t, lat, lon), _gga(t, lat, lon), _sentence("GPVTG,0.0,T,,M,0.0,N,0.0,K")]
    text = "\n".join(lines)
    fixes = parse_fischer_gps(text)
    lats, lons, secs = _plain_reader(text)
    np.testing.assert_array_equal(fixes.lat, lats)
    np.testing.assert_array_equal(fixes.lon, lons)
    np.testing.assert_array_equal(fixes.t_s, secs)
    query = FischerFixes(fixes.lat[::-1].copy() + 1e-5, fixes.lon[::-1].copy(), fixes.t_s)
    assert match_fixes(fixes, query).tolist() == _plain_matches(
        (lats, lons), (list(query.lat), list(query.lon)))


def test_gsv_vtg_gsa_and_bad_lines_are_skipped() -> None:
    text = "\n".join([
        _sentence("GPGSV,1,1,01,02,15,123,40"), _sentence("GPGSA,A,3,02,,,,,,,,,,,,1.0,1.0,1.0"),
        _sentence("GPVTG,0.0,T,,M,0.0,N,0.0,K"), "# a comment",
        _rmc("100000.00", LAT0, LON0)[:-2] + "00",  # wrong checksum
        _rmc("100001.00", LAT0, LON0),
    ])
    fixes = parse_fischer_gps(text)
    assert len(fixes) == 1 and fixes.t_s.tolist() == [0]
    assert fixes.skipped == {"GSV": 1, "GSA": 1, "VTG": 1, "unparsable": 1}


def test_zero_fixes_are_dropped() -> None:
    text = "\n".join([_rmc("100000", 0.0, LON0), _rmc("100001", LAT0, 0.0),
                      _rmc("100002", LAT0, LON0)])
    fixes = parse_fischer_gps(text)
    assert fixes.t_s.tolist() == [0] and fixes.lat[0] == pytest.approx(LAT0, abs=1e-6)
    assert fixes.skipped == {"zero": 2}


def test_a_fix_needs_both_coordinates_changed() -> None:
    text = "\n".join([
        _rmc("100000", LAT0, LON0),
        _rmc("100001", LAT0 + 0.001, LON0),   # only latitude changed
        _rmc("100002", LAT0, LON0 + 0.001),   # only longitude changed
        _rmc("100003", LAT0 + 0.001, LON0 + 0.001),
    ])
    fixes = parse_fischer_gps(text)
    assert fixes.t_s.tolist() == [0, 3]
    assert fixes.skipped == {"unchanged": 2}


def test_a_fix_must_step_more_than_1e_4_degrees_from_the_last_kept() -> None:
    text = "\n".join([
        _rmc("100000", LAT0, LON0),
        _rmc("100001", LAT0 + 6e-5, LON0 + 6e-5),    # 0.85e-4 deg: dropped
        _rmc("100002", LAT0 + 8e-5, LON0 + 8e-5),    # 1.13e-4 deg from the first: kept
        _rmc("100003", LAT0 + 1.4e-4, LON0 + 1.4e-4),  # 0.85e-4 from the last kept: dropped
    ])
    fixes = parse_fischer_gps(text)
    assert fixes.t_s.tolist() == [0, 2]
    assert fixes.skipped == {"near": 2}


def test_times_are_whole_seconds_from_the_first_kept_fix_across_midnight() -> None:
    text = "\n".join([
        _rmc("235958.90", LAT0, LON0),
        _rmc("235959.99", LAT0 + 0.001, LON0 + 0.001),
        _rmc("000001.10", LAT0 + 0.002, LON0 + 0.002),
    ])
    assert parse_fischer_gps(text).t_s.tolist() == [0, 1, 3]


def test_void_fixes_count_like_any_other() -> None:
    text = "\n".join([_rmc("100000", LAT0, LON0, status="V"),
                      _gga("100001", LAT0 + 0.001, LON0 + 0.001)])
    assert parse_fischer_gps(text).t_s.tolist() == [0, 1]


def _fixes(lat: list[float]) -> FischerFixes:
    a = np.asarray(lat, dtype=np.float64)
    return FischerFixes(a, a * 0 + LON0, np.arange(a.size, dtype=np.int64))


def test_the_first_six_queries_search_the_first_quarter() -> None:
    ref = _fixes([0.0, 1, 2, 3, 4, 5, 6, 7])  # first quarter: fixes 0 and 1
    qry = _fixes([5.0, 6.0])
    assert match_fixes(ref, qry).tolist() == [1, 1]


def test_later_queries_search_from_the_match_five_steps_back() -> None:
    ref = _fixes([float(v) for v in range(40)])
    # Queries 0-5 sit on 0..5; query 6 is nearest fix 0, but its window starts at the
    # match of query 1 (fix 1); query 7 is nearest fix 30 and may go there.
    qry = _fixes([0.0, 1, 2, 3, 4, 5, 0.0, 30.0])
    assert match_fixes(ref, qry).tolist() == [0, 1, 2, 3, 4, 5, 1, 30]


def test_the_ground_truth_adds_video_beginning(tmp_path: Path) -> None:
    ref = _fixes([0.0, 1, 2, 3, 4, 5, 6, 7])
    qry = _fixes([0.1, 1.1, 1.9])
    gt = fischer_ground_truth(ref, qry, reference_offset_s=100.5, query_offset_s=200.25)
    assert gt.method == "gps"
    assert gt.query_t_us.tolist() == [200_250_000, 201_250_000, 202_250_000]
    assert gt.reference_t_us.tolist() == [100_500_000, 101_500_000, 101_500_000]
    assert gt.place.tolist() == [0, 1, 2]
    back = read_ground_truth(write_ground_truth(gt, tmp_path / "gt.csv"))
    assert back.reference_t_us.tolist() == gt.reference_t_us.tolist()
    assert back.params["rules"] == "fischer2020"


def test_a_log_without_fixes_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "empty.nmea"
    path.write_text(_sentence("GPGSV,1,1,01,02,15,123,40") + "\n")
    with pytest.raises(AnnotationError, match=r"empty\.nmea"):
        read_fischer_gps(path)
    with pytest.raises(AnnotationError, match="does not exist"):
        read_fischer_gps(tmp_path / "missing.nmea")
