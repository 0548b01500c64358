"""The same TrueType subsets in the report's PDFs, made from a font already cut down once.

Every PDF a report saves embeds its fonts as TrueType subsets (``pdf.fonttype = 42``, which the
paper style needs: ``report.style``).  matplotlib makes each subset with fontTools from the whole
font file, and most of that time is not the few glyphs a figure uses but reading the font's
layout tables (DejaVu Sans' GPOS kerning, GSUB) and computing their closure: about 150 ms for
each PDF's DejaVu Sans, 90 ms for its oblique face (mathtext), which was a quarter of the
figures' time.

``subsets_from_a_smaller_font`` (a context manager around the saving) makes two changes, neither
to what is embedded:

1. **Subset a subset.**  Once per process and font file, matplotlib's own subsetting
   (``_backend_pdf_ps.get_glyphs_subset``, so its options: glyph names kept, recommended
   glyphs, its dropped tables) cuts the font to the glyphs a report can use (``REPERTOIRE``:
   ASCII, Latin-1, Greek, dashes, the minus sign); each figure's subset is then made by the same
   function from that smaller font, about a third of the time.  fontTools keeps the glyphs'
   original order and the layout tables' closure within the repertoire, so the subset of the
   subset is the subset of the font, byte for byte (``tests/test_report.py`` checks the
   report's PDFs against matplotlib's own path).  A figure needing a glyph outside the
   repertoire is subset from the whole font, as matplotlib does.
2. **The same subset once.**  Figures of a kind share their glyphs (the same labels, the same
   digits), so a subset made once in a process is reused: half of a paper report's subsets.

3. **Kept on disk.**  Both (the cut-down font, each figure's subset) are also kept in the
   on-disk cache (``sphere_track.cache``: ``fonts/``), keyed by the font file (path, size,
   modification time, face), the glyphs, and the matplotlib and fontTools versions that made
   them, so a later process (another report, each `paper` worker) reads the bytes it would
   make instead of making them again: ~0.8 s of CPU a report.  What is read is what was made,
   byte for byte; a file that cannot be read or written is made afresh.

matplotlib's function is swapped only inside the context, and only in this process.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path

REPERTOIRE = (*range(0x20, 0x7F), *range(0xA0, 0x100), *range(0x391, 0x3CA),
              *range(0x2010, 0x2028), 0x2212)  # code points, mapped to glyphs through each font's cmap

_SMALL: dict[tuple[str, int], tuple[bytes, dict[int, int]] | None] = {}  # font → cut-down font, gid map
_DONE: dict[tuple[str, int, frozenset], tuple[bytes, dict[int, int]]] = {}  # one figure's subset


_DISK_FORMAT = 1  # bump when what a stored entry holds changes


def _disk_path(fontfile, what: object) -> Path | None:
    """Where the cut-down font (``what="repertoire"``) or one glyph set's subset of ``fontfile``
    is kept on disk; None for a font that is not a file here."""
    try:
        st = os.stat(str(fontfile))
    except (OSError, TypeError, ValueError):
        return None
    import fontTools
    import matplotlib

    from sphere_track.cache import cache_dir, key_of

    key = key_of("pdf-font-subset", _DISK_FORMAT, str(fontfile), int(getattr(fontfile, "face_index", 0)),
                 st.st_size, st.st_mtime_ns, matplotlib.__version__, fontTools.version, what)
    return cache_dir() / "fonts" / f"subset-{key}.bin"


def _stored(path: Path | None, make: Callable[[], tuple[bytes, dict[int, int]]]) -> tuple[bytes, dict[int, int]]:
    """``make()``'s (font bytes, glyph index map), read from ``path`` when a process made it
    before, else made and written there (4-byte length, the map as JSON, the font's bytes)."""
    if path is not None:
        try:
            raw = path.read_bytes()
            n = int.from_bytes(raw[:4], "big")
            index = json.loads(raw[4:4 + n])
            from sphere_track.cache import mark_used

            mark_used(path)  # in use: kept by `cache --prune`
            return raw[4 + n:], {int(k): int(v) for k, v in index.items()}
        except (OSError, ValueError):
            pass
    data, index = make()
    if path is not None:
        from sphere_track.cache import write_atomic

        head = json.dumps({str(k): v for k, v in index.items()}).encode()
        write_atomic(path, len(head).to_bytes(4, "big") + head + data)
    return data, index


class _FontBytes(io.BytesIO):
    """A font in memory where matplotlib's subsetting expects a ``FontPath`` (it reads
    ``face_index``; fontTools opens a file object as it opens a path)."""

    face_index = 0


def _font_bytes(font) -> bytes:
    from matplotlib.backends import _backend_pdf_ps

    return _backend_pdf_ps.font_as_file(font).getvalue()


def _small(original, fontfile) -> tuple[bytes, dict[int, int]] | None:
    """The font cut to ``REPERTOIRE`` by matplotlib's own subsetting, with the glyph index map from
    the whole font's ids to the small font's; None for a font file that cannot be read here."""
    key = (str(fontfile), int(getattr(fontfile, "face_index", 0)))
    if key not in _SMALL:
        try:
            from matplotlib.ft2font import FT2Font

            ft = FT2Font(str(fontfile)) if key[1] == 0 else None  # a collection's other faces: left alone
            cmap = ft.get_charmap() if ft is not None else {}
            gids = {cmap[c] for c in REPERTOIRE if c in cmap}
            if not gids:
                _SMALL[key] = None
            else:
                def make() -> tuple[bytes, dict[int, int]]:
                    with original(fontfile, gids) as sub:
                        return _font_bytes(sub.font), dict(sub.glyph_index_map)

                _SMALL[key] = _stored(_disk_path(fontfile, ["repertoire", sorted(gids)]), make)
        except Exception:  # noqa: BLE001 - no small font: every subset from the whole font
            _SMALL[key] = None
    return _SMALL[key]


def _subset(original, fontfile, glyphs) -> tuple[bytes, dict[int, int]]:
    """One figure's subset: its bytes and the whole font's glyph ids → the subset's."""
    glyphs = frozenset(glyphs)
    key = (str(fontfile), int(getattr(fontfile, "face_index", 0)), glyphs)
    done = _DONE.get(key)
    if done is not None:
        return done

    def make() -> tuple[bytes, dict[int, int]]:
        small = _small(original, fontfile)
        if small is not None and glyphs <= small[1].keys():
            data, to_small = small
            with original(_FontBytes(data), {to_small[g] for g in glyphs}) as sub:
                return _font_bytes(sub.font), {g: sub.glyph_index_map[to_small[g]] for g in glyphs}
        with original(fontfile, set(glyphs)) as sub:
            return _font_bytes(sub.font), dict(sub.glyph_index_map)

    out = _stored(_disk_path(fontfile, ["glyphs", sorted(glyphs)]), make)
    _DONE[key] = out
    return out


@contextlib.contextmanager
def subsets_from_a_smaller_font() -> Iterator[None]:
    """matplotlib's PDF backend subsetting its TrueType fonts as described above, inside the
    context; its own function again afterwards."""
    from fontTools.ttLib import TTFont
    from matplotlib.backends import _backend_pdf_ps as P

    original = P.get_glyphs_subset
    if getattr(original, "_sphere_track", False):  # nested: already swapped
        yield
        return

    def get_glyphs_subset(fontfile, glyphs):
        data, index_map = _subset(original, fontfile, glyphs)
        # opened as fontTools' subsetting opens a font (no timestamp or bounds recomputed), so
        # matplotlib's saving of it gives back these bytes
        font = TTFont(io.BytesIO(data), lazy=True, recalcBBoxes=False, recalcTimestamp=False)
        return P.SubsetResults(font, dict(index_map))._as_cm()

    get_glyphs_subset._sphere_track = True  # type: ignore[attr-defined]
    P.get_glyphs_subset = get_glyphs_subset
    try:
        yield
    finally:
        P.get_glyphs_subset = original
