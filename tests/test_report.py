"""Reports (`physkel analyze`) on a real two-person NTU recording: the PNG is a real, big image; the HTML
page has one table per body whose repaired-interval counts match an independent correction run; a bad
extension or a missing matplotlib is a one-line ValueError."""
import struct
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from physkel.drivers.files import read_recording
from physkel.dynamics.offline import Settings, correct_recording
from physkel.service.report import write_report

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TWO_PEOPLE = SHARED_DATA / "kinect_v2" / "ntu" / "S017C003P020R002A058.skeleton"


@pytest.fixture(scope="module")
def rec():
    if not TWO_PEOPLE.is_file():
        pytest.skip(f"{TWO_PEOPLE} not present")
    return read_recording(TWO_PEOPLE)


class Tables(HTMLParser):
    """The body tables of a report page: {body id: [row cells, ...]}, header row included."""

    def __init__(self):
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.rows = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table" and attrs.get("class") == "body":
            self.rows = self.tables.setdefault(attrs["data-body"], [])
        elif tag == "tr" and self.rows is not None:
            self.rows.append([])

    def handle_endtag(self, tag):
        if tag == "table":
            self.rows = None

    def handle_data(self, data):
        if self.rows and data.strip():
            self.rows[-1].append(data.strip())


def test_png_report(rec, tmp_path):
    out = tmp_path / "report.png"
    summary = write_report(rec, out, Settings(), source=str(TWO_PEOPLE))
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert width > 800 and height > 800
    assert summary.startswith("report.png: 2 bodies, ") and "repaired intervals" in summary


def test_html_tables_match_correction(rec, tmp_path):
    out = tmp_path / "report.html"
    write_report(rec, out, Settings(), source=str(TWO_PEOPLE))
    page = out.read_text(encoding="utf-8")
    assert "data:image/png;base64," in page
    parser = Tables()
    parser.feed(page)
    _, results, _ = correct_recording(rec, Settings())
    assert sorted(parser.tables) == sorted(str(r.track.id) for r in results)
    for res in results:
        header, *rows = parser.tables[str(res.track.id)]
        names = res.model.layout.names
        expected = np.bincount([k for k, _, _ in res.intervals], minlength=len(names))
        got = {row[0]: int(row[header.index("repaired intervals")]) for row in rows}
        assert got == {names[k]: expected[k] for k in res.model.layout.model_order()}
        assert sum(got.values()) == len(res.intervals) > 0


def test_bad_extension(rec, tmp_path):
    with pytest.raises(ValueError, match=r"\.pdf"):
        write_report(rec, tmp_path / "report.pdf", Settings(), source="x")


def test_without_matplotlib(rec, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(ValueError, match=r"pip install 'physkel\[plot\]'"):
        write_report(rec, tmp_path / "report.png", Settings(), source="x")
