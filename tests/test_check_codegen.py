"""benchmarks/check_codegen.py reads a library's floating-point arithmetic function by function
and tells which functions' instruction sequences changed (two tiny libraries built here)."""

import platform
import shutil
import subprocess

import pytest

from benchmarks import check_codegen

pytestmark = pytest.mark.skipif(
    platform.machine() != "x86_64" or not (shutil.which("g++") and shutil.which("objdump")),
    reason="x86-64 with g++ and objdump",
)

SOURCE = """
extern "C" double fused(double a, double b, double c) { return a * b + c; }
extern "C" double same(double a, double b) { return a / b - a; }
"""


def _library(tmp_path, name, flags):
    src = tmp_path / f"{name}.cc"
    src.write_text(SOURCE)
    out = tmp_path / f"{name}.so"
    subprocess.run(["g++", "-O2", "-shared", "-fPIC", *flags, str(src), "-o", str(out)],
                   check=True)
    return out


def test_a_contracted_product_is_reported_and_an_unchanged_function_is_not(tmp_path):
    plain = check_codegen.arithmetic(_library(tmp_path, "plain", ["-mfma", "-ffp-contract=off"]))
    fma = check_codegen.arithmetic(_library(tmp_path, "fma", ["-mfma", "-ffp-contract=fast"]))
    assert plain["fused"] == ["vmulsd", "vaddsd"]
    assert len(fma["fused"]) == 1 and fma["fused"][0].startswith("vfmadd")
    assert plain["same"] == fma["same"] == ["vdivsd", "vsubsd"]
    shared, changed, gone, added = check_codegen.compare(plain, fma)
    assert changed == ["fused"] and "same" in shared and gone == added == []
    assert check_codegen.compare(plain, plain)[1] == []
