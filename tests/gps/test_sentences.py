from __future__ import annotations

import datetime as dt
import math
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.errors import GpsError
from evpr_dataset.gps import fit_clock, fit_sentences, parse_gps_url
from evpr_dataset.gps.clock import utc_us
from evpr_dataset.gps.fake import log_lines, synthetic_epochs, with_checksum
from evpr_dataset.gps.sentences import UERE_M, LineFramer, SentenceReader, checksum_ok
from evpr_dataset.groundtruth.nmea import read_nmea_text

GGA = "$GPGGA,095317.799,2712.6397,S,15303.1210,E,1,05,07.5,13.1,M,42.2,M,,*44"


def test_the_framer_keeps_sentences_and_counts_every_other_byte() -> None:
    f = LineFramer()
    bad = b"\x8f\xfe~~noise\r\n"
    wrong_sum = GGA[:-2].encode() + b"00\r\n"
    got = f.feed(GGA.encode()[:20])
    assert got == [] and f.bad_bytes == 0  # half a sentence waits for the rest
    got = f.feed(GGA.encode()[20:] + b"\r\n" + bad + wrong_sum + b"$GPZDA,1,2,3\r\n")
    assert got == [GGA, "$GPZDA,1,2,3"]  # a sentence without checksum is accepted
    assert f.bad_bytes == len(bad) + len(wrong_sum)
    f.feed(b"\xff" * 1000)  # a wrong baud rate: no line end ever comes
    assert f.bad_bytes == len(bad) + len(wrong_sum) + 1000


def test_checksums() -> None:
    assert checksum_ok(GGA.encode()) and checksum_ok(b"$GPTXT,hello")
    assert not checksum_ok(GGA[:-1].encode()) and not checksum_ok(b"$GPTXT,x*ZZ")
    assert with_checksum(GGA[1:-3]) == GGA


def test_a_gga_fix_has_ellipsoid_altitude_and_a_covariance_from_hdop() -> None:
    r = SentenceReader()
    fix = r.take(5, GGA)
    assert fix is not None and fix.t_us == 5
    assert (fix.latitude_deg, fix.longitude_deg) == pytest.approx((-27.210661, 153.05201667))
    assert fix.altitude_m == pytest.approx(13.1 + 42.2)
    sigma = 7.5 * UERE_M[1]
    assert fix.covariance is not None
    assert np.reshape(fix.covariance, (3, 3)) == pytest.approx(
        np.diag([sigma**2, sigma**2, 4 * sigma**2]))
    assert (fix.status, fix.service) == (0, 1)
    assert (r.satellites, r.hdop) == (5, 7.5)


def test_void_fixes_give_no_fix_and_rmc_gives_one_only_without_gga() -> None:
    r = SentenceReader()
    void_gga = "$GPGGA,095257.809,2712.6404,S,15303.1201,E,0,00,00.0,4.0,M,42.2,M,,*7B"
    void_rmc = "$GPRMC,095257.809,V,2712.6404,S,15303.1201,E,0.00,0.00,080407,,,A*64"
    assert r.take(1, void_rmc) is None and r.take(2, void_gga) is None
    rmc = "$GPRMC,095317.799,A,2712.6397,S,15303.1210,E,1.78,92.94,080407,,,A*45"
    only_rmc = SentenceReader().take(3, rmc)
    assert only_rmc is not None and math.isnan(only_rmc.altitude_m) and only_rmc.covariance is None
    assert r.take(4, rmc) is None  # this receiver sends GGA: the fix comes from there


def test_clock_pairs_take_the_date_from_rmc_and_zda_across_midnight() -> None:
    r = SentenceReader()
    day = dt.date(2024, 3, 9)
    r.take(1_000, with_checksum("GPZDA,235959.50,09,03,2024,00,00"))
    r.take(2_000, with_checksum("GPGGA,000000.50,2712.6397,S,15303.1210,E,1,05,1.0,13.1,M,42.2,"
                                "M,,"))
    fit = r.clock.fit()
    assert fit is not None and fit.epochs == 2
    assert fit.reference_gps_us == utc_us(day, ((23 * 60 + 59) * 60 + 59) * 10**6 + 500_000)
    assert fit.span_s == pytest.approx(1.0)


def test_the_shared_receiver_log_gives_its_fixes_and_a_clock(shared_dir: Path) -> None:
    _, text = read_nmea_text(shared_dir / "event_data/nmea/gpsd_haicom-305N.log")
    lines = log_lines(text)
    # Each sentence received 3 s after its epoch, plus 5 ms per sentence of the epoch so
    # far, on a host clock 50 ppm fast; untimed sentences belong to the last timed one's.
    day, tod, host, prev, k = dt.date(2007, 4, 8), 0, [], None, 0
    for s in lines:
        field = s.split(",")[1] if s[3:6] in ("GGA", "RMC") else ""
        if field:
            h, m, sec = int(field[:2]), int(field[2:4]), float(field[4:])
            tod = round(((h * 60 + m) * 60 + sec) * 1e6)
        gps = utc_us(day, tod)
        k = 0 if gps != prev else k + 1
        prev = gps
        host.append(gps + 3_000_000 + round((gps - utc_us(day, 0)) * 50e-6) + 5_000 * k)
    r = SentenceReader()
    fixes = [r.take(t, s) for t, s in zip(host, lines, strict=True)]
    valid_gga = [s for s in lines if s[3:6] == "GGA" and s.split(",")[6] not in ("0", "")]
    # One fix per valid GGA; the RMCs before the first GGA are void in this log.
    assert sum(f is not None for f in fixes) == len(valid_gga) == 68
    assert r.unparsable == 0
    fit = r.clock.fit()
    assert fit is not None and fit.epochs == 74  # the log's RMC epochs (GGA share them)
    assert fit.drift_ppm == pytest.approx(50.0, abs=0.5)
    offset_at_ref = 3_000_000 + (fit.reference_gps_us - utc_us(day, 0)) * 50e-6
    assert fit.offset_us == pytest.approx(offset_at_ref, abs=20)


def test_the_clock_fit_recovers_offset_and_drift_despite_late_sentences() -> None:
    rng = np.random.default_rng(3)
    gps = 1_700_000_000_000_000 + np.arange(3600) * 1_000_000  # an hour at 1 Hz
    host = gps + 2_500_000 + np.rint((gps - gps[0]) * 30e-6).astype(np.int64)
    host += rng.integers(20_000, 21_000, gps.size)  # the receiver's output delay
    late = rng.choice(gps.size, 200, replace=False)
    host[late] += rng.integers(50_000, 400_000, late.size)  # a busy host, now and then
    fit = fit_clock(gps, host)
    assert fit is not None and fit.epochs == 3600 and fit.used < 3600 - 150
    assert fit.offset_us == pytest.approx(2_520_500, abs=100)
    assert fit.drift_ppm == pytest.approx(30.0, abs=0.05)
    mapped = fit.to_host_us(gps)
    assert np.median(np.abs(mapped - host)) < 1000
    assert fit_clock([], []) is None
    one = fit_clock([10], [15])
    assert one is not None and (one.offset_us, one.drift_ppm) == (5.0, 0.0)


def test_fit_sentences_reads_a_recordings_stamped_sentences() -> None:
    start = dt.datetime(2025, 6, 1, 8, 0, tzinfo=dt.UTC)
    gen = synthetic_epochs(hz=10, start=start)
    base = int(start.timestamp() * 1e6)
    pairs = [(base + 1_000_000 + k * 100_000 + j * 5_000, s)
             for k in range(50) for j, s in enumerate(next(gen))]
    fit = fit_sentences(pairs)
    assert fit is not None and fit.epochs == 50
    assert fit.offset_us == pytest.approx(1_000_000, abs=1) and fit.drift_ppm == pytest.approx(0)


@pytest.mark.parametrize(("url", "problem"), [
    ("serial://", "names no port"), ("serial:///dev/ttyUSB0?baud=9601", "not a serial rate"),
    ("serial:///dev/ttyUSB0?speed=9600", "unknown option 'speed'"),
    ("gpsd://host:99999", "port"), ("usb://", "unknown scheme"), ("/dev/ttyUSB0", "(none)"),
])
def test_bad_gps_urls_say_what_is_wrong(url: str, problem: str) -> None:
    with pytest.raises(GpsError, match=r"use|rate|option|port") as info:
        parse_gps_url(url)
    assert problem in str(info.value)


def test_gps_urls() -> None:
    s = parse_gps_url("serial:///dev/ttyUSB0?baud=4800")
    assert (s.kind, s.path, s.baud) == ("serial", "/dev/ttyUSB0", 4800)
    g = parse_gps_url("gpsd://")
    assert (g.kind, g.host, g.port) == ("gpsd", "127.0.0.1", 2947)
