"""The dataset catalog: the packaged Brisbane-Event-VPR facts and user catalogs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evpr_dataset.datasets import CatalogError, load_catalog, parse_catalog

SHARED_META = (Path(__file__).resolve().parents[3] / "shared" / "event_data" / "annotations"
               / "brisbane_event_vpr_metadata.json")


def test_packaged_brisbane_catalog() -> None:
    cat = load_catalog("brisbane-event-vpr")
    assert list(cat.traverses) == ["sunset1", "sunset2", "daytime", "morning", "sunrise",
                                   "night"]
    assert cat.sensor_size == (346, 260)
    assert cat.color_filter == "RGBG"
    assert cat.default_offset_table == "ensemble-event-vpr"
    s1 = cat.traverse("sunset1")
    assert s1.bag.name == "dvs_vpr_2020-04-21-17-03-03.bag"
    assert s1.offset_s("ensemble-event-vpr") == pytest.approx(1587452582.35)
    assert s1.offset_s("sparse-event-vpr") == pytest.approx(1587452593.35)
    assert cat.url(s1.bag).endswith("/dvs_vpr_2020-04-21-17-03-03.bag?download=1")
    assert cat.url(s1.nmea, "http://127.0.0.1:9/x/") == \
        "http://127.0.0.1:9/x/20200421_170039-sunset1_concat.nmea"


@pytest.mark.skipif(not SHARED_META.is_file(), reason="needs ../shared (the collected metadata)")
def test_packaged_catalog_equals_the_collected_metadata() -> None:
    meta = json.loads(SHARED_META.read_text())["traverses"]
    cat = load_catalog("brisbane-event-vpr")
    assert set(meta) == set(cat.traverses)
    for name, m in meta.items():
        t = cat.traverse(name)
        assert t.bag.md5 == m["bag_md5_tonic_1.7.0"]
        assert t.nmea.md5 == m["nmea_md5_tonic_1.7.0"]
        assert t.nmea.name == m["consumer_nmea_zenodo"]
        assert t.video_beginning["ensemble-event-vpr"] == m["video_beginning_ensemble_event_vpr"]
        assert t.video_beginning["sparse-event-vpr"] == m["video_beginning_sparse_event_vpr"]
        assert t.parquet == m["hf_parquet"]


def test_unknown_traverse_and_table_name_the_valid_ones() -> None:
    cat = load_catalog("brisbane-event-vpr")
    with pytest.raises(CatalogError, match=r"sunset3.*sunset1, sunset2"):
        cat.traverse("sunset3")
    with pytest.raises(CatalogError, match="choose one of: ensemble-event-vpr"):
        cat.offset_table("nope")
    with pytest.raises(CatalogError, match="no video_beginning for traverse 'night'"):
        cat.traverse("night").offset_s("sparse-event-vpr")


def test_bad_catalog_files(tmp_path: Path) -> None:
    with pytest.raises(CatalogError, match="neither a known dataset"):
        load_catalog(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CatalogError, match="not a readable JSON catalog"):
        load_catalog(bad)
    raw: dict[str, object] = {}
    with pytest.raises(CatalogError, match="a catalog is a JSON object"):
        parse_catalog([], "x.json")
    with pytest.raises(CatalogError, match="has no 'traverses'"):
        parse_catalog(raw, "x.json")
