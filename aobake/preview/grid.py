"""Labelled grids of equal panels: a column label over each column, a row label left of each row,
every label wrapped (and, for a word longer than its space, set smaller) so that no text is ever
cut off at a panel's edge. Used by every picture aobake writes: the contact sheets, the frame
strips and the terrain preview."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

log = logging.getLogger("aobake")

FONT = 15  # pixels; labels shrink to MIN_FONT before a word is broken
MIN_FONT = 9
MARGIN = 6  # pixels of label background around the text
GAP = 4  # pixels between panels
ROW_LABEL_WIDTH = 150
LABEL_BACKGROUND = 0.08
TEXT = (0.92, 0.92, 0.92)


def text_width(text: str, size: int) -> int:
    """Width in pixels of `text` set at `size` by OpenImageIO's default font."""
    import OpenImageIO as oiio

    return oiio.ImageBufAlgo.text_size(text, size).width if text else 0


def wrap(text: str, width: int, size: int = FONT) -> tuple[list[str], int]:
    """(lines, font size) that set `text` within `width` pixels: lines broken at spaces (and at
    explicit newlines); a word too wide even at MIN_FONT is broken between characters. Joining
    the lines with spaces gives the text back, newlines turned to spaces."""
    words_of = [line.split() for line in text.split("\n")]
    longest = max((text_width(w, size) for ws in words_of for w in ws), default=0)
    while longest > width and size > MIN_FONT:
        size -= 1
        longest = max(text_width(w, size) for ws in words_of for w in ws)
    lines: list[str] = []
    for words in words_of:
        line = ""
        for word in words:
            for piece in _pieces(word, width, size):
                candidate = f"{line} {piece}" if line else piece
                if line and text_width(candidate, size) > width:
                    lines.append(line)
                    line = piece
                else:
                    line = candidate
        lines.append(line)
    return lines, size


def _pieces(word: str, width: int, size: int) -> list[str]:
    """A word as pieces each at most `width` wide (the word itself when it fits)."""
    if text_width(word, size) <= width:
        return [word]
    pieces, piece = [], ""
    for ch in word:
        if piece and text_width(piece + ch, size) > width:
            pieces.append(piece)
            piece = ""
        piece += ch
    return pieces + [piece]


def line_height(size: int) -> int:
    return size + 4


def label_height(text: str, width: int) -> int:
    """Pixels of height a label of `text` takes in a strip `width` wide."""
    lines, size = wrap(text, width - 2 * MARGIN)
    return len(lines) * line_height(size) + 2 * MARGIN


def label(text: str, width: int, height: int | None = None) -> np.ndarray:
    """(height, width, 3) float label: `text` wrapped in light gray on dark, top left."""
    import OpenImageIO as oiio

    lines, size = wrap(text, width - 2 * MARGIN)
    height = height if height is not None else len(lines) * line_height(size) + 2 * MARGIN
    buf = oiio.ImageBuf(oiio.ImageSpec(width, height, 3, "float"))
    oiio.ImageBufAlgo.fill(buf, (LABEL_BACKGROUND,) * 3)
    for k, line in enumerate(lines):
        baseline = MARGIN + (k + 1) * line_height(size) - 4
        if line and not oiio.ImageBufAlgo.render_text(buf, MARGIN, baseline, line, size, textcolor=TEXT):
            log.warning("preview: cannot draw labels (%s)", buf.geterror() or oiio.geterror())
            break
    pixels = buf.get_pixels(oiio.FLOAT)
    return np.asarray(pixels, dtype=np.float64).reshape(height, width, 3)


def header_height(col_labels: list[str], width: int) -> int:
    """Height of the column-label strip over panels `width` wide."""
    return max(label_height(t, width) for t in col_labels) if col_labels else 0


def grid(cells: Sequence[Sequence[np.ndarray | None]], row_labels: list[str], col_labels: list[str]) -> np.ndarray:
    """(h, w, 3) picture: column labels on top, then per row its label and its panels.

    cells : rows of (s, s', 3) panels, all one size; None (or a short row) leaves the cell blank.
    Size: w = ROW_LABEL_WIDTH + columns * (s' + GAP); h = header_height + the rows' heights, each
    GAP + max(s, its label's height) (a row grows rather than cut its label).
    """
    first = next(p for r in cells for p in r if p is not None)
    ph, pw = first.shape[:2]
    ncols = max(len(col_labels), max(len(r) for r in cells))
    head = header_height(col_labels, pw)
    texts = [label(row_labels[r] if r < len(row_labels) else "", ROW_LABEL_WIDTH) for r in range(len(cells))]
    heights = [max(ph, t.shape[0]) for t in texts]
    out = np.full((head + sum(heights) + GAP * len(cells), ROW_LABEL_WIDTH + ncols * (pw + GAP), 3),
                  LABEL_BACKGROUND)
    for c, words in enumerate(col_labels):
        x = ROW_LABEL_WIDTH + GAP + c * (pw + GAP)
        out[:head, x:x + pw] = label(words, pw, head)
    y = head + GAP
    for row, text, h in zip(cells, texts, heights):
        out[y:y + text.shape[0], :ROW_LABEL_WIDTH] = text
        for c, panel in enumerate(row):
            if panel is not None:
                x = ROW_LABEL_WIDTH + GAP + c * (pw + GAP)
                out[y:y + ph, x:x + pw] = panel[..., :3]
        y += h + GAP
    return out
