"""The numbers of a 3964R telegram are what KRL's %f writes, nothing that float() also
happens to take."""

from __future__ import annotations

import pytest

from drivers.serial3964 import telegrams as tg


@pytest.mark.parametrize(
    "number", ["1_0", "1_000.5", "nan", "-inf", "infinity", "0x10", "1e", "e5", "--1", "1.2.3"]
)
def test_a_pose_number_that_is_not_a_plain_decimal_is_refused(number):
    with pytest.raises(tg.TelegramFormatError, match=r"is not a number|not finite") as error:
        tg.decode_request(f"CORR {number} 0 0 0 0 0".encode())
    assert "CORR X=" in str(error.value)  # names the field, for the FAIL BADMSG text


@pytest.mark.parametrize(
    ("number", "value"),
    [("1", 1.0), ("-0.5000", -0.5), ("+2", 2.0), (".5", 0.5), ("5.", 5.0), ("1e-3", 0.001)],
)
def test_plain_decimals_are_read(number, value):
    telegram = tg.decode_request(f"TRAIN 0 0 0 0 0 {number}".encode())
    assert telegram.pose == (0.0, 0.0, 0.0, 0.0, 0.0, value)


def test_what_the_daemon_sends_reads_back():
    pose = (1.25, -0.5, 0.0, 0.1, -0.0001, 99999.0)
    assert tg.decode_answer(tg.move(pose)).pose == pytest.approx(pose)
