"""Figure 12: the box plots are a valid SVG document and a decodable PNG image."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from backend.trials.plots import PNG_DPI, SIZE_IN, boxplot_png, boxplot_svg
from backend.trials.stats import ROWS

from .conftest import paper_like_trials

SVG = "{http://www.w3.org/2000/svg}"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def trials():
    return paper_like_trials()


@pytest.fixture(scope="module")
def svg(trials) -> bytes:
    """Drawn once for the module: a figure takes a while on a busy machine."""
    return boxplot_svg(trials)


def svg_texts(svg: bytes) -> str:
    root = ET.fromstring(svg)
    assert root.tag == f"{SVG}svg"
    return " ".join("".join(element.itertext()) for element in root.iter(f"{SVG}text"))


def test_svg_is_valid_with_a_panel_per_step_and_both_modes(svg):
    texts = svg_texts(svg)
    for label in (*ROWS, "conventional", "assisted", "12 (operator, set) pairs", "time (s)"):
        assert label in texts
    assert "p < 0.001" in texts or "p = " in texts


def test_svg_is_reproducible(trials, svg):
    assert boxplot_svg(trials) == svg


def test_png_decodes_to_the_figure_size(trials):
    png = boxplot_png(trials)
    assert png.startswith(PNG_MAGIC)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    height, width = (round(v * PNG_DPI) for v in SIZE_IN[::-1])
    assert image.shape == (height, width, 3)
    assert image.std() > 10  # something is drawn


def test_no_data_still_gives_a_figure_that_says_so():
    texts = svg_texts(boxplot_svg([]))
    assert "no complete pairs" in texts
    png = boxplot_png([])
    assert cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR) is not None
