"""imupose.options (the one typed KEY=VALUE parser) and imupose.jsonio (bounded JSON)."""

from __future__ import annotations

import json
import math
from typing import Literal

import pytest
import torch

from imupose.errors import ImuposeError, InputFileError
from imupose.jsonio import MAX_JSON_DEPTH, load_json, nesting_depth, parse_json
from imupose.options import (
    callable_schema,
    check_device,
    coerce,
    parse_options,
    parse_value,
)


@pytest.mark.parametrize("text, value", [
    ("1e2", 100.0), ("5e-4", 5e-4), ("-1E+3", -1000.0), (".5", 0.5), ("16", 16),
    ("true", True), ("no", False), ("null", None), ("[1e2, 2]", [100.0, 2]),
    ("'1e2'", "1e2"), ("cross", "cross"),
])
def test_parse_value_reads_yaml_with_yaml12_numbers(text, value):
    got = parse_value(text)
    assert got == value and type(got) is type(value)


def test_parse_value_bad_yaml_is_one_error():
    with pytest.raises(InputFileError, match="-O x: expected a YAML value"):
        parse_value("[1, 2", "-O x")
    with pytest.raises(InputFileError, match="-O x"):
        parse_value("9" * 5000, "-O x")  # beyond Python's int-string limit


@pytest.mark.parametrize("tp, value, expected", [
    (int, 2.5, "an integer"), (int, True, "an integer"), (int, "x", "an integer"),
    (int, float("inf"), "an integer"), (float, float("nan"), "a finite number"),
    (float, 10**400, "a finite number"), (float, "abc", "a number"),
    (bool, "maybe", "true or false"), (bool, 1, "true or false"),
    (str, 3, "a string"), (Literal["a", "b"], "c", "one of"),
    (tuple[int, int], [1], "2 values"), (list[int], 3, "a list"),
    (float | None, "x", "a number or null"),
])
def test_coerce_rejects_with_field_expected_and_got(tp, value, expected):
    with pytest.raises(InputFileError) as e:
        coerce(tp, value, None, "num_bins", label="-O {}")
    assert str(e.value).startswith(f"-O num_bins: expected {expected}")
    assert ", got " in str(e.value)


def test_coerce_accepts_integral_numbers_in_any_notation():
    assert coerce(int, 1e3, None, "n") == 1000 and type(coerce(int, 1e3, None, "n")) is int
    assert coerce(int, "1e3", None, "n") == 1000
    assert coerce(float, 3, None, "x") == 3.0 and coerce(float, "5e-4", None, "x") == 5e-4
    assert coerce(tuple[int, int], [64, 6.4e1], None, "s") == (64, 64)


def _method(bundle, heatmaps, min_confidence: float = 0.0, ransac=False, refine="taylor",
            batch_frames: int = 256, config=None, progress=False):
    return None


def test_callable_schema_from_annotations_and_defaults():
    schema = callable_schema(_method, skip=2)
    assert schema == {"min_confidence": float, "ransac": bool, "refine": str,
                      "batch_frames": int, "config": schema["config"]}
    assert "progress" not in schema and "bundle" not in schema

    def open_kwargs(bundle, **kw):
        return None

    assert callable_schema(open_kwargs, skip=1) is None


def test_parse_options_typed_unknown_and_ranges():
    schema = callable_schema(_method, skip=2)
    assert parse_options(["min_confidence=1e-1", "ransac=true", "batch_frames=1e1"], "-O",
                         schema) == {"min_confidence": 0.1, "ransac": True, "batch_frames": 10}
    with pytest.raises(InputFileError, match=r"-O bogus: expected an option of method 'x': "
                       r"one of \['batch_frames', 'config', .*got an unknown option"):
        parse_options(["bogus=1"], "-O", schema, "method 'x'")
    with pytest.raises(InputFileError, match="-O batch_frames: expected an integer >= 1, got 0"):
        parse_options(["batch_frames=0"], "-O", schema)
    with pytest.raises(InputFileError, match="-O batch_frames: expected an integer, got 2.5"):
        parse_options(["batch_frames=2.5"], "-O", schema)
    with pytest.raises(InputFileError, match="KEY=VALUE"):
        parse_options(["noequals"], "-O", schema)


def test_device_must_exist_here():
    assert check_device("cpu", "--device") == "cpu"
    missing = f"cuda:{torch.cuda.device_count()}"  # one past the last GPU (or any, if none)
    with pytest.raises(InputFileError, match=rf"--device: expected a device of this machine.*"
                       rf"got '{missing}'"):
        check_device(missing, "--device")
    if not torch.cuda.is_available():
        with pytest.raises(InputFileError, match="CUDA is not available"):
            check_device("cuda", "-O device")
    with pytest.raises(InputFileError, match="auto"):
        check_device("auto", "--device")  # only where allowed (the training config)
    assert check_device("auto", "device", allow_auto=True) == "auto"


def test_psm_methods_take_psm_config_fields_typed():
    from imupose.commands.estimate import method_options

    assert method_options("psm", ["epsilon_mm=1e2", "num_bins=8"]) == {
        "epsilon_mm": 100.0, "num_bins": 8}
    with pytest.raises(InputFileError, match="-O num_bins: expected an integer, got 2.5"):
        method_options("psm", ["num_bins=2.5"])


def test_the_fuser_takes_fusion_config_fields_typed_and_only_those():
    import dataclasses

    from imupose.commands.estimate import fuser_options
    from imupose.fusion.config import FusionConfig, fusion_config

    assert fuser_options(["lam=0.3", "num_depths=1e2", "root_band_mm=null"]) == {
        "lam": 0.3, "num_depths": 100, "root_band_mm": None}
    with pytest.raises(InputFileError, match="--fuse-option num_depths: expected an integer"):
        fuser_options(["num_depths=2.5"])
    with pytest.raises(InputFileError, match="--fuse-option config: expected an option"):
        fuser_options(["config=1"])  # the dataclass itself is not a command-line value
    # The defaults live in FusionConfig alone; the overrides replace fields by name.
    assert fusion_config() == FusionConfig()
    assert fusion_config(FusionConfig(num_depths=8), lam=0.3) == dataclasses.replace(
        FusionConfig(), num_depths=8, lam=0.3)
    with pytest.raises(ImuposeError, match=r"unknown option\(s\) \['lamda'\]"):
        fusion_config(lamda=0.3)


# --------------------------------------------------------------------------- jsonio


def test_nesting_depth_ignores_brackets_in_strings():
    assert nesting_depth('{"a": [1, [2, {"b": "[[[[{{{"}]]}') == 4
    assert nesting_depth("3") == 0
    assert nesting_depth(r'["a\"[[[", []]') == 2


def test_deep_json_is_one_error_not_recursion(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputFileError, match=rf"deep.json: nesting: expected JSON nested at "
                       rf"most {MAX_JSON_DEPTH} levels.*got 100000 levels"):
        load_json(p)
    ok = "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH
    assert isinstance(parse_json(ok), list)


def test_json_errors_name_the_file_and_place(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"a": 1,\n "b": }')
    with pytest.raises(InputFileError, match=r"bad.json: line 2 column 7: expected valid JSON"):
        load_json(p)
    p.write_bytes(b'{"a": "\xff"}')
    with pytest.raises(InputFileError, match="UTF-8"):
        load_json(p)
    with pytest.raises(InputFileError, match="a directory"):
        load_json(tmp_path)
    with pytest.raises(InputFileError, match="no such file"):
        load_json(tmp_path / "missing.json")
    p.write_text("[" + "9" * 5000 + "]")
    with pytest.raises(InputFileError, match="bad.json: contents: expected valid JSON"):
        load_json(p)
    p.write_text(json.dumps({"x": [float("nan")]}))
    assert math.isnan(load_json(p)["x"][0])  # NaN literals are data (missing readings)


def test_arg_number_for_argparse():
    import argparse

    from imupose.options import arg_number

    assert arg_number(int, 0)("1e3") == 1000 and arg_number(float, 0, 1)(".5") == 0.5
    for parse, text in ((arg_number(int, 0), "-1"), (arg_number(int), "2.5"),
                        (arg_number(float, 0, 1), "nan"), (arg_number(float), "inf"),
                        (arg_number(float, 0, 1), "abc")):
        with pytest.raises(argparse.ArgumentTypeError, match=f"got {text!r}"):
            parse(text)
