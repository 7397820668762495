"""A short, seeded fuzz of every parser of untrusted bytes (``tests/fuzz/targets.py``).

Hypothesis generates the garbage (biased towards the bytes each format is
made of: sync words, CRC-like pairs, NMEA punctuation and sentence heads),
derandomised so CI runs the same inputs every time; each input must also
finish well within a second (no hang).  ``python -m tests.fuzz.run`` runs
the same targets coverage-guided for a million inputs each.
"""

from __future__ import annotations

import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.targets import TARGETS

# Pieces of each format, so generated garbage often looks almost valid.
ATOMS = {
    "frames": [b"\xa5", b"\x5a", b"\xa5\x5a", b"\xa5\x5a\x19", b"\xa5\x5a\x19\x01",
               b"\xa5\x5a\x19\x02", b"\x19", b"\x00" * 4, b"\xff" * 4],
    "nmea": [b"$", b"*", b",", b"\r\n", b"\n", b"\r", b"$GPGGA,", b"$GPRMC,", b"$GPVTG,",
             b"$GPGSA,", b"$GPZDA,", b"$GNGGA,120001.000,", b"120001.000", b"A,", b"V,",
             b"0012.7000,S,", b"07829.4000,W,", b"1,08,0.91,", b"*00", b"*7F", b"\x00",
             b"\xff", b"$" + b"9" * 130],
    "ubx": [b"\xb5", b"\x62", b"\xb5\x62", b"\xb5\x62\x01\x07", b"\xb5\x62\x01\x07\x5c\x00",
            b"\xb5\x62\x01\x04\x12\x00", b"\xb5\x62\x05\x01\x02\x00", b"\xff\xff",
            b"$GNGGA,", b"\r\n"],
    "messages": [b"\x80", b"\x81\xa1v\x01", b"\xc0", b"\xc2", b"\xc3", b"\xcb\x7f\xf8" + b"\0" * 6,
                 b"\xd9\x05hello", b"\xc4\x03abc", b"\x91", b"\xdc\xff\xff", b"\xdd\xff\xff\xff",
                 b"\xd4\x01\x02", b"\xcf" + b"\xff" * 8],
}


def inputs(name: str):
    piece = st.one_of(st.binary(max_size=64), st.sampled_from(ATOMS[name]))
    return st.tuples(st.binary(min_size=8, max_size=8), st.lists(piece, max_size=12)).map(
        lambda t: t[0] + b"".join(t[1]))


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_parser_keeps_valid_input_and_never_raises_given_generated_garbage_when_fed(name):
    target = TARGETS[name]
    slowest_s = []

    @settings(max_examples=200, derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(inputs(name))
    def run(data):
        t0 = time.perf_counter()
        target(data)
        slowest_s.append(time.perf_counter() - t0)

    run()
    assert max(slowest_s) < 1.0, f"an input took {max(slowest_s):.2f} s"


# Inputs the coverage-guided run found (tests/fuzz/run.py), kept so they stay fixed.
FOUND = {
    # A frame of an unknown type whose CRC the fuzzer solved: its 31 bytes were
    # consumed but not counted in skipped_bytes.
    "frames": ["0102030405070408a55a190304070801a55a19030408a55a19010300000708a55a1901a55a19"
               "049c5aa45a19010300000708a55a1901a55a1904a55a"],
    # A valid GGA at the end of the garbage, its line ending lost: it ends where the
    # next sentence begins and is data (the property, not the parser, was wrong).
    "nmea": [(b"\x01\x00\x00\x00\x01\x02\x00\x00\x00\x03\x04\x05\x06\x07\x08$GPGGA,"
              b"150001.000,0012.6000,S,07829.4000,W,1,08,0.90,2800.0,M,26.0,M,,*5C").hex()],
    # A false UBX sync (class NAV, claimed length 256) at the end of the garbage holds the
    # next epoch until 256 bytes have come: the end of the stream must release it.
    "ubx": ["0102030405060708b56201000000010412d4d853531cb4101f2b0001020304050607080203"
            "0405060708b56201000000010412d4d853531eb4101f2b000102030000000000000000000000"
            "0000000000000000000000000405060708b56201000001041280b92a000400000000d400"],
}


@pytest.mark.parametrize("name, hex_input", [(n, h) for n, hs in FOUND.items() for h in hs])
def test_parser_holds_its_properties_given_input_the_fuzzer_found_when_fed(name, hex_input):
    TARGETS[name](bytes.fromhex(hex_input))
