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


def test_a_function_whose_parameters_changed_is_compared_under_its_new_name():
    base = {"void f<double>(int)": ["vmulsd", "vaddsd"], "g(double)": ["vdivsd"],
            "h(int) #2": ["vaddsd"]}
    new = {"void f<double>(int, Work const*)": ["vmulsd", "vaddsd"], "g(double)": ["vdivsd"],
           "h(int, int) #2": ["vsubsd"]}
    shared, changed, gone, added = check_codegen.compare(base, new)
    assert set(shared) == {"void f<double>(int, Work const*)", "g(double)", "h(int, int) #2"}
    assert changed == ["h(int, int) #2"] and gone == added == []
    # two candidates on one side: not paired
    new["void f<double>(float)"] = ["vmulsd"]
    shared, changed, gone, added = check_codegen.compare(base, new)
    assert gone == ["void f<double>(int)"] and len(added) == 2


def test_the_operand_forms_of_one_fused_multiply_add_compare_equal(tmp_path):
    """vfmadd132 / 213 / 231 differ in which register holds the addend, not in the arithmetic."""
    src = tmp_path / "f.s"
    src.write_text(".text\n.globl f\nf:\nvfmadd231pd %ymm1,%ymm2,%ymm0\nvfmadd132sd %xmm1,%xmm2,%xmm0\n"
                   "vfnmadd213pd %ymm1,%ymm2,%ymm0\nret\n")
    out = tmp_path / "f.so"
    subprocess.run(["g++", "-shared", "-nostdlib", str(src), "-o", str(out)], check=True)
    assert check_codegen.arithmetic(out)["f"] == ["vfmaddpd", "vfmaddsd", "vfnmaddpd"]
