"""The C boundary's table, iteration.c and the ctypes bindings agree."""

import re

import numpy as np
import pytest

from vicmpc.common.solvers import boundary, native
from vicmpc.common.solvers.boundary import (
    FUNCTIONS,
    LAYOUTS,
    NEWTON,
    SOLVE,
    Argument,
    CFunction,
    Layout,
    c_header,
)
from vicmpc.common.solvers.iteration_kernel import IterationKernel

SOURCE = native.SOURCE.read_text()


def test_every_argument_and_field_is_used_by_its_name_in_the_c_source():
    for function in FUNCTIONS:
        for argument in function.arguments:
            name = f"{function.prefix}_{argument.name.upper()}"
            assert re.search(rf"\b{name}\b", SOURCE), f"{function.name} never uses {name}"
    for layout in LAYOUTS:
        for field in layout.fields:
            name = f"{layout.prefix}_{field.upper()}"
            assert re.search(rf"\b{name}\b", SOURCE), f"{name} is not used"


def test_the_c_source_indexes_no_argument_or_field_by_number():
    arrays = r"(arg|evaluate|newton|again|trial|accept|kkt|info|values|settings|scalars)"
    assert not re.findall(rf"\b{arrays}\[\d", SOURCE)
    assert not re.findall(r"[A-Z]\]\[\d", SOURCE)  # a field of another call's argument


def test_the_c_signatures_are_the_tables():
    found = re.findall(r"^int (vicmpc_\w+)\(int (\w+), int (\w+), double \*\*arg\)$", SOURCE,
                       flags=re.MULTILINE)
    assert sorted(found) == sorted((f.name, f.first, f.second) for f in FUNCTIONS)


def test_the_header_defines_each_name_once():
    header = c_header()
    names = re.findall(r"\b[A-Z][A-Z0-9_]*\b", header)
    assert len(names) == len(set(names))
    assert "NEWTON_MU, NEWTON_DELTA, NEWTON_TAU" in header
    assert "NEWTON_ARGUMENTS" in header and "STEP_FIELDS" in header
    twice = CFunction("vicmpc_x", "N", "unused", (Argument("w", "n"), Argument("W", "n")))
    with pytest.raises(ValueError, match="defined twice"):
        c_header((twice,), ())


def test_a_layout_packs_every_field_once_in_its_order():
    layout = Layout("PAIR", ("first", "second"), "two values")
    assert layout.pack(second=2, first=1) == [1, 2]
    assert (layout.first, layout.second, layout.size) == (0, 1, 2)
    with pytest.raises(ValueError, match="PAIR takes"):
        layout.pack(first=1)
    with pytest.raises(AttributeError, match="no field 'third'"):
        _ = layout.third


@pytest.mark.skipif(not native.available(3), reason="no C compiler")
def test_the_bindings_hand_over_the_kernels_arrays_in_the_tables_order():
    m, N = 3, 5
    kernel = IterationKernel(m, N)
    assert kernel.native
    calls = {"vicmpc_evaluate": kernel._evaluate, "vicmpc_newton": kernel._newton,
             "vicmpc_trial": kernel._trial, "vicmpc_accept": kernel._accept}
    for function in FUNCTIONS:
        if function is SOLVE:
            continue
        call = calls[function.name]
        assert [a.size for a in call._arrays] == function.sizes(m, N)
        assert call._function.argtypes == function.argtypes()
        for argument, array in zip(function.arguments, call._arrays, strict=True):
            if argument.name != "work":
                assert array is getattr(kernel, argument.name, array)
    assert kernel._newton._arrays[NEWTON.index("mu")] is kernel.mu
    assert (kernel._newton._second, kernel._again._second) == (1, 0)  # factor, re-solve
    assert kernel._again._arrays[NEWTON.index("c")] is kernel.c_again
    assert kernel._again._arrays[NEWTON.index("step_info")] is kernel.correction_info
    assert kernel._accept._first == boundary.dimensions(m, N)["nw"]
    assert len(kernel._solve._pointers) == len(SOLVE.arguments)


def test_a_missing_array_is_named():
    with pytest.raises(ValueError, match="vicmpc_trial: no array for w_trial, mu"):
        native.ordered(boundary.TRIAL, {name: np.zeros(1) for name in (
            "zeta0", "params", "scale", "M", "lower", "upper", "weight", "centre", "target",
            "eps", "values", "c_trial")})
