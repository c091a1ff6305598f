"""Glyph tables: how line-drawing and code-page characters become the one byte per cell we store.

NLE's datasets (and so the models trained on them) see NetHack's *plain ASCII* symbols whatever
graphics option the player used, because NLE's converter folds DECgraphics and IBMgraphics back
to the default symbols with dgamelaunch's ``stripgfx`` tables. We fold the same way so screens
decoded here look like NLE's, and extend the idea to UTF-8 recordings (NetHack 3.7's ``Enhanced``
symsets draw with the Unicode images of the same CP437 / DEC glyphs).

The tables (built from NetHack's own default symbol for each map feature; where two features share
a glyph the later feature in NetHack's list wins, exactly as in NLE):

DEC special graphics (``ESC ( 0`` / ``ESC ) 0`` + SO), keyed by the ASCII byte the program sent::

    `  -> }    (pool, lava, water)          a  -> |    (open door; NLE's choice)
    g  -> #    (tree)                       {  -> #    (iron bars)
    j k l m n v w -> -   (corners, T walls)  t u -> |  (T walls)
    x  -> |    (vertical wall, beams)       q  -> -    (horizontal wall, beams)
    o s -> -   (scan-line swallow/explosion) ~  -> .    (room, doorway, ice, bridges)
    y  -> <    (up ladder)                  z  -> >    (down ladder)

    every other byte sent in DEC mode is stored as that byte.

IBMgraphics / CP437 (files that are not valid UTF-8), keyed by the byte::

    B3 B4 C3 -> |      C4 DA BF C0 D9 C5 C1 C2 -> -      FA -> .      FE -> |
    F0 F1 B0 B1 -> #   F4 -> {      F7 -> }

    every other byte is stored as is (as NLE does).

UTF-8 recordings: each character takes one cell. Code points that are the CP437 images of the bytes
above (U+2502 │, U+2500 ─, U+250C ┌, ..., U+00B7 ·, U+25A0 ■, U+2261 ≡, U+00B1 ±, U+2591 ░,
U+2592 ▒, U+2320 ⌠, U+2248 ≈) fold like those bytes; the Unicode images of DEC glyphs that CP437
lacks fold like DEC (U+25C6 ◆ and U+2666 ♦ -> }, U+22C5 ⋅ -> ., U+23BA ⎺ / U+23BD ⎽ -> -,
U+2264 ≤ -> <, U+2265 ≥ -> >, U+03C0 π -> #). ▒ is both CP437's lit corridor and DEC's ``a``;
in UTF-8 text we read it as the corridor (``#``), which is what NetHack's Enhanced symset means
by it. Any other code point below 256 is stored as its Latin-1 byte; anything else as ``0x1A``
(ASCII SUB, "character not representable"), never as a printable byte that NetHack uses for a
symbol.
"""
from __future__ import annotations

# ---- DEC special graphics ------------------------------------------------------------------------
DEC_TO_ASCII: dict[int, int] = {
    ord("`"): ord("}"), ord("a"): ord("|"), ord("g"): ord("#"), ord("{"): ord("#"),
    ord("j"): ord("-"), ord("k"): ord("-"), ord("l"): ord("-"), ord("m"): ord("-"),
    ord("n"): ord("-"), ord("v"): ord("-"), ord("w"): ord("-"), ord("o"): ord("-"),
    ord("s"): ord("-"), ord("q"): ord("-"), ord("t"): ord("|"), ord("u"): ord("|"),
    ord("x"): ord("|"), ord("~"): ord("."), ord("y"): ord("<"), ord("z"): ord(">"),
}

# ---- IBMgraphics (CP437) -------------------------------------------------------------------------
CP437_TO_ASCII: dict[int, int] = {
    0xB3: ord("|"), 0xB4: ord("|"), 0xC3: ord("|"), 0xFE: ord("|"),
    0xC4: ord("-"), 0xDA: ord("-"), 0xBF: ord("-"), 0xC0: ord("-"), 0xD9: ord("-"),
    0xC5: ord("-"), 0xC1: ord("-"), 0xC2: ord("-"),
    0xFA: ord("."),
    0xF0: ord("#"), 0xF1: ord("#"), 0xB0: ord("#"), 0xB1: ord("#"),
    0xF4: ord("{"), 0xF7: ord("}"),
}

SUBSTITUTE = 0x1A  # stored for a character we cannot represent in one byte


def _byte_table(mapping: dict[int, int]) -> bytes:
    table = bytearray(range(256))
    for k, v in mapping.items():
        table[k] = v
    return bytes(table)


# bytes.translate tables: applied to every run of printable bytes.
DEC_TABLE = _byte_table(DEC_TO_ASCII)
CP437_TABLE = _byte_table(CP437_TO_ASCII)
# A DEC-mode run in a CP437 file: DEC folding for 0x60-0x7E, CP437 folding for the high bytes.
DEC_CP437_TABLE = _byte_table({**CP437_TO_ASCII, **DEC_TO_ASCII})

# Unicode images of the DEC glyphs (VT100 standard mapping), for the DEC-only additions below
# and for engines that render DEC mode as Unicode.
DEC_UNICODE: dict[int, str] = {
    ord("`"): "\u25c6", ord("a"): "\u2592", ord("f"): "\u00b0", ord("g"): "\u00b1",
    ord("j"): "\u2518", ord("k"): "\u2510", ord("l"): "\u250c", ord("m"): "\u2514",
    ord("n"): "\u253c", ord("o"): "\u23ba", ord("p"): "\u23bb", ord("q"): "\u2500",
    ord("r"): "\u23bc", ord("s"): "\u23bd", ord("t"): "\u251c", ord("u"): "\u2524",
    ord("v"): "\u2534", ord("w"): "\u252c", ord("x"): "\u2502", ord("y"): "\u2264",
    ord("z"): "\u2265", ord("{"): "\u03c0", ord("|"): "\u2260", ord("}"): "\u00a3",
    ord("~"): "\u00b7",
}


# Other code points emulators use for the same DEC glyphs (asciinema's avt, for one).
DEC_UNICODE_ALT: dict[int, str] = {ord("`"): "\u2666", ord("~"): "\u22c5"}


def _unicode_map() -> dict[int, int]:
    m: dict[int, int] = {}
    # DEC images first, then CP437 images override (so U+2592 reads as CP437's corridor).
    for table in (DEC_UNICODE, DEC_UNICODE_ALT):
        for dec, uni in table.items():
            if dec in DEC_TO_ASCII:
                m[ord(uni)] = DEC_TO_ASCII[dec]
    for byte, ascii_ in CP437_TO_ASCII.items():
        m[ord(bytes([byte]).decode("cp437"))] = ascii_
    return m


UNICODE_TO_ASCII: dict[int, int] = _unicode_map()


class _UnicodeFold(dict):
    """str.translate table: known glyphs fold to ASCII, other code points >= 256 to SUB."""

    def __missing__(self, cp: int) -> int:
        return cp if cp < 256 else SUBSTITUTE


UNICODE_FOLD = _UnicodeFold(UNICODE_TO_ASCII)


def fold_text(text: str) -> bytes:
    """A decoded (UTF-8) run of characters -> one stored byte per character."""
    if text.isascii():
        return text.encode("ascii")
    return text.translate(UNICODE_FOLD).encode("latin-1")


def fold_unicode_char(ch: str, dec_first: bool = False) -> int:
    """One character rendered by a Unicode engine -> the stored byte.

    ``dec_first`` reads U+2592 as DEC ``a`` (an engine that rendered a DEC-mode ``a``).
    """
    cp = ord(ch)
    if dec_first and cp == 0x2592:
        return DEC_TO_ASCII[ord("a")]
    if cp in UNICODE_TO_ASCII:
        return UNICODE_TO_ASCII[cp]
    return cp if cp < 256 else SUBSTITUTE
