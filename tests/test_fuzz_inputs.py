"""The fuzz loop of benchmarks/fuzz_inputs.py with a small count (CI): every reader answers
a mutated or hostile file with success or one ImuposeError; nothing runs, nothing is lost."""

from __future__ import annotations

import importlib.util
import io
import os
import pickle
import random
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("fuzz_inputs",
                                               ROOT / "benchmarks" / "fuzz_inputs.py")
fuzz_inputs = importlib.util.module_from_spec(_spec)
sys.modules["fuzz_inputs"] = fuzz_inputs  # dataclasses look their module up there
_spec.loader.exec_module(fuzz_inputs)

# Inputs per CI run (the benchmark runs 12 000); IMUPOSE_FUZZ_INPUTS raises it locally.
CI_INPUTS = int(os.environ.get("IMUPOSE_FUZZ_INPUTS", "520"))


def test_attacks_would_run_code_if_loaded_unsafely(tmp_path):
    """The oracle can fail: each attack creates the marker when read without protection."""
    marker = tmp_path / fuzz_inputs.MARKER_NAME
    pickle.loads(fuzz_inputs._pickle_attack(str(marker), lambda x: {(9, 1): x}))  # noqa: S301
    assert marker.exists()
    marker.unlink()
    yaml.unsafe_load(fuzz_inputs._yaml_attack(str(marker)).decode().splitlines()[0])
    assert marker.exists()
    marker.unlink()
    data = fuzz_inputs._npz_attack(str(marker), {"limb_dirs": np.zeros((2, 8, 3))})
    with np.load(io.BytesIO(data), allow_pickle=True) as z:
        for k in z.files:
            z[k]
    assert marker.exists()


def test_mutations_are_seeded_and_change_the_input():
    rng_a, rng_b = random.Random(5), random.Random(5)
    seed = b'{"a": [1.5, 2, {"b": "c"}]}'
    a = [fuzz_inputs.mutate_bytes(seed, rng_a) for _ in range(20)]
    b = [fuzz_inputs.mutate_bytes(seed, rng_b) for _ in range(20)]
    assert a == b and sum(x != seed for x in a) >= 15


def test_fuzz_readers_no_traceback_no_code_no_loss(tmp_path):
    formats, failures = fuzz_inputs.fuzz(CI_INPUTS, seed=17, cli_every=10, work=tmp_path,
                                         save_failures=tmp_path / "failures")
    report = fuzz_inputs.table(formats)
    assert not failures, report + "\n" + "\n".join(
        f"{f.format}: {f.what}: {f.detail}" for f in failures[:10])
    total = sum(f.stats["inputs"] for f in formats)
    assert total == CI_INPUTS
    for f in formats:
        s = f.stats
        assert s["inputs"] > 0 and s["accepted"] + s["clean"] == s["inputs"], report
        assert s["clean"] > 0, report  # the mutations do reach the checks
    assert sum(f.stats["accepted"] for f in formats) > 0, report  # and not only errors
    assert sum(f.stats["cli"] for f in formats) > 0, report


@pytest.mark.parametrize("name", ["bundle-npz", "h36m-pkl", "train-yaml", "imu-npz"])
def test_every_attack_is_refused(tmp_path, name):
    formats = {f.name: f for f in fuzz_inputs.build_formats(tmp_path / "seeds")}
    f = formats[name]
    marker = tmp_path / fuzz_inputs.MARKER_NAME
    path = tmp_path / f.filename
    path.write_bytes(f.attack(str(marker)))
    from imupose.errors import ImuposeError

    with pytest.raises(ImuposeError):
        f.read(path)
    assert not marker.exists()
