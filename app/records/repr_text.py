"""msgspec's JSON text of a block of rows turned into CSV rows in ``repr``'s layout, in one
compiled pass (app/records/runlog.py's fast path; its probe and tests/test_runlog.py check the
result against ``repr`` byte for byte).

msgspec writes a float64 with Ryu, the same shortest round-trip digits as ``repr``, in another
layout; this pass rewrites, number by number:

* ``0.0000D...`` (msgspec is fixed down to 1e-5, ``repr`` from 1e-4 up) -> ``D.DDDe-05``;
* an exponent without sign or padding (``1e-7``, ``1e16``) -> ``1e-07``, ``1e+16``;
* ``null`` (NaN) -> an empty field; ``],[`` (a row's end) -> a newline; the outer brackets go.
"""

from __future__ import annotations

import numpy as np
from numba import njit

COMMA, MINUS, DOT, ZERO, NINE = ord(","), ord("-"), ord("."), ord("0"), ord("9")
OPEN, CLOSE, NEWLINE, LETTER_E, LETTER_N, PLUS = (ord("["), ord("]"), ord("\n"), ord("e"),
                                                  ord("n"), ord("+"))


@njit(cache=True, nogil=True)
def _rewrite(src: np.ndarray, out: np.ndarray) -> int:  # pragma: no cover - compiled
    """Write the CSV text of ``src`` (``[[a,b],[c,null]]``) into ``out``; returns its length.
    ``out`` holds at least ``len(src) + 2 * (number of 'e' in src) + 1`` bytes. One pass: each
    byte is read and written once."""
    n = src.size - 2  # without the closing "]]"
    i, k = 2, 0  # past the opening "[["
    while i < n:
        c = src[i]
        if c == COMMA:
            out[k] = COMMA
            k += 1
            i += 1
        elif c == CLOSE:  # "],[": the next row
            out[k] = NEWLINE
            k += 1
            i += 3
        elif c == LETTER_N:  # null: NaN, an empty field
            i += 4
        else:  # a number, up to the next "," or "]"
            if c == MINUS:
                out[k] = MINUS
                k += 1
                i += 1
            if (src[i] == ZERO and src[i + 1] == DOT and src[i + 2] == ZERO and i + 6 < n
                    and src[i + 3] == ZERO and src[i + 4] == ZERO and src[i + 5] == ZERO):
                # 0.0000D... (1e-5 <= |x| < 1e-4; never 0.0000 alone): D[.DDD]e-05
                out[k] = src[i + 6]
                k += 1
                i += 7
                if ZERO <= src[i] <= NINE:
                    out[k] = DOT
                    k += 1
                    while ZERO <= src[i] <= NINE:
                        out[k] = src[i]
                        k += 1
                        i += 1
                out[k] = LETTER_E
                out[k + 1] = MINUS
                out[k + 2] = ZERO
                out[k + 3] = ZERO + 5
                k += 4
                continue
            c = src[i]
            while c != COMMA and c != CLOSE:
                out[k] = c
                k += 1
                i += 1
                if c == LETTER_E:  # the exponent: a sign always, two digits at least
                    if src[i] == MINUS:
                        out[k] = MINUS
                        i += 1
                    else:
                        out[k] = PLUS
                    k += 1
                    if not ZERO <= src[i + 1] <= NINE:
                        out[k] = ZERO
                        k += 1
                c = src[i]
    out[k] = NEWLINE
    return k + 1


def rows_text(encoded: bytes) -> bytes:
    """The CSV rows (each ending in a newline) of msgspec's JSON text of a list of rows of
    floats (at least one row)."""
    src = np.frombuffer(encoded, dtype=np.uint8)
    # a number grows by an exponent's sign and padding at most; everything else shrinks
    out = np.empty(src.size + 2 * encoded.count(b"e") + 1, dtype=np.uint8)
    return out[:_rewrite(src, out)].tobytes()
