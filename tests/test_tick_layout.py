"""The tick kernel's boundary declared once (common/tick_layout.py): the generated C header
and the ctypes structure follow the table."""

import re

import pytest

from vicmpc.common import tick, tick_layout

pytestmark = pytest.mark.skipif(not tick.available(), reason="no C compiler for the tick kernel")


def test_generated_header_declares_every_field_in_order():
    declared = re.findall(r"^\s+(?:int|(?:const )?double \*|double|long long \*|"
                          r"unsigned char \*) (\w+)", tick_layout.header(), re.M)
    assert declared == [name for name, _, _ in tick_layout.FIELDS]
    assert [name for name, _ in tick._Context._fields_] == declared
    for name, value in tick_layout.CONSTANTS.items():
        assert f"#define VICMPC_TICK_{name} {value}\n" in tick_layout.header()
