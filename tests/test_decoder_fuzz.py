"""The decoder fuzz of ``benchmarks/fuzz_decoder.py`` on 5,000 seeded inputs: only DecodeError
escapes ``decode``, every valid encoding decodes to its message, every input known to be
invalid is refused. No timing here: the benchmark prints the decode times (10^5 inputs)."""

from __future__ import annotations

import hashlib
import importlib.util
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from teleop.errors import DecodeError
from teleop.messages import MESSAGE_TYPES, TorqueCommand, decode, encode

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz_decoder.py"
INPUTS = 5000
SEED = 20240607


def _load_benchmark():
    """The benchmark module, loaded from its file: ``benchmarks/`` is no package and is not on
    ``sys.path`` under pytest (tests import their helpers from ``tests/`` only)."""
    spec = importlib.util.spec_from_file_location("fuzz_decoder", BENCHMARK)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # NamedTuple and dataclasses look their module up
    spec.loader.exec_module(module)
    return module


fuzz = _load_benchmark()


@pytest.fixture(scope="module")
def corpus() -> list:
    return list(fuzz.cases(INPUTS, SEED))


def test_the_corpus_reaches_every_category_and_type(corpus: list) -> None:
    assert set(Counter(c.category for c in corpus)) == set(fuzz.CATEGORIES)
    assert {c.cls for c in corpus if c.category == "valid"} == set(MESSAGE_TYPES)
    assert {c.cls for c in corpus if c.category == "bitflip"} == set(MESSAGE_TYPES)
    # deep nesting of 100,000 levels and payloads over the caps are in it
    assert max(len(c.payload) for c in corpus if c.category == "deep") > 100_000
    assert any(len(c.payload) > c.cls.MAX_BYTES for c in corpus)


def test_only_decode_error_escapes(corpus: list) -> None:
    outcomes: Counter = Counter()
    for case in corpus:
        for expected in (None, case.cls):
            try:
                decode(case.payload, expected)
            except DecodeError as err:  # anything else fails the test with its traceback
                assert fuzz.BUG_MARKER not in str(err), fuzz.show(case, expected)
                outcomes["refused"] += 1
            else:
                outcomes["decoded"] += 1
    assert outcomes["refused"] > INPUTS and outcomes["decoded"] > INPUTS // 10


def test_every_valid_encoding_decodes_to_its_message(corpus: list) -> None:
    valid = [c for c in corpus if c.msg is not None]
    assert len(valid) > INPUTS // 10
    for case in valid:
        for expected in (None, case.cls):
            msg = decode(case.payload, expected)
            assert type(msg) is case.cls and msg == case.msg, fuzz.show(case, expected)
    for case in valid:
        if case.category == "valid":  # built with the message classes and encode
            assert case.payload == encode(case.msg)


def test_every_input_known_invalid_is_refused(corpus: list) -> None:
    refused = [c for c in corpus if c.refuse]
    assert len(refused) > INPUTS // 2
    for case in refused:
        for expected in (None, case.cls):
            with pytest.raises(DecodeError):
                decode(case.payload, expected)


def test_the_benchmarks_checks_pass_and_can_fail(corpus: list) -> None:
    for case in corpus[:500]:
        calls = fuzz.run_case(case)
        assert len(calls) == 2 and all(call.ns >= 0 for call in calls)
    good, other = [c for c in corpus if c.category == "valid" and c.cls is TorqueCommand][:2]
    lies = (
        good._replace(refuse=True),  # a valid encoding claimed invalid
        good._replace(payload=good.payload[:-1]),  # a truncated one claimed valid
        good._replace(msg=other.msg),  # claimed to decode to another message
    )
    for case in lies:
        with pytest.raises(fuzz.FuzzError):
            fuzz.run_case(case)


def test_the_inputs_depend_on_the_seed_only() -> None:
    first = [c.payload for c in fuzz.cases(200, SEED)]
    assert first != [c.payload for c in fuzz.cases(200, SEED + 1)]
    # the same in another interpreter with another hash seed (set and dict orders of strings)
    script = (
        "import hashlib, importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('fuzz_decoder', {str(BENCHMARK)!r})\n"
        "m = importlib.util.module_from_spec(spec); sys.modules['fuzz_decoder'] = m\n"
        "spec.loader.exec_module(m)\n"
        f"print(hashlib.sha256(b''.join(c.payload for c in m.cases(200, {SEED}))).hexdigest())\n"
    )
    runs = [
        subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONHASHSEED": hash_seed})
        for hash_seed in ("1", "2")
    ]  # fmt: skip
    digests = {run.communicate(timeout=60)[0].strip() for run in runs}
    assert [run.returncode for run in runs] == [0, 0]
    assert digests == {hashlib.sha256(b"".join(first)).hexdigest()}
