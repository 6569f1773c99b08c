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
    ``out`` holds at least ``len(src) + 2 * (number of 'e' in src) + 1`` bytes."""
    n = src.size - 2  # without the closing "]]"
    i, k = 2, 0  # past the opening "[["
    while i < n:
        c = src[i]
        if c == COMMA:
            out[k] = COMMA
            k += 1
            i += 1
            continue
        if c == CLOSE:  # "],[": the next row
            out[k] = NEWLINE
            k += 1
            i += 3
            continue
        if c == LETTER_N:  # null: NaN, an empty field
            i += 4
            continue
        # a number: up to the next "," or "]"
        end = i
        while end < n and src[end] != COMMA and src[end] != CLOSE:
            end += 1
        j = i
        if src[j] == MINUS:
            out[k] = MINUS
            k += 1
            j += 1
        if (end - j >= 7 and src[j] == ZERO and src[j + 1] == DOT and src[j + 2] == ZERO
                and src[j + 3] == ZERO and src[j + 4] == ZERO and src[j + 5] == ZERO):
            # 0.0000D... (1e-5 <= |x| < 1e-4): D[.DDD]e-05
            out[k] = src[j + 6]
            k += 1
            if end - j > 7:
                out[k] = DOT
                k += 1
                for m in range(j + 7, end):
                    out[k] = src[m]
                    k += 1
            for b in (LETTER_E, MINUS, ZERO, ZERO + 5):
                out[k] = b
                k += 1
        else:
            while j < end and src[j] != LETTER_E:
                out[k] = src[j]
                k += 1
                j += 1
            if j < end:  # the exponent: a sign always, two digits at least
                out[k] = LETTER_E
                k += 1
                j += 1
                if src[j] == MINUS:
                    out[k] = MINUS
                    j += 1
                else:
                    out[k] = PLUS
                k += 1
                if end - j == 1:
                    out[k] = ZERO
                    k += 1
                for m in range(j, end):
                    out[k] = src[m]
                    k += 1
        i = end
    out[k] = NEWLINE
    return k + 1


def rows_text(encoded: bytes) -> bytes:
    """The CSV rows (each ending in a newline) of msgspec's JSON text of a list of rows of
    floats (at least one row)."""
    src = np.frombuffer(encoded, dtype=np.uint8)
    # a number grows by an exponent's sign and padding at most; everything else shrinks
    out = np.empty(src.size + 2 * encoded.count(b"e") + 1, dtype=np.uint8)
    return out[:_rewrite(src, out)].tobytes()
