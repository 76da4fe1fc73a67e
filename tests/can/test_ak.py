"""CubeMars AK-series MIT mode: codec against hand-computed bytes, model ranges as configuration."""

from __future__ import annotations

import pytest

from exoctrl.can import ak
from exoctrl.can.messages import FrameError
from exoctrl.errors import InputError

AK80_9 = ak.AK_MODELS["AK80-9"]  # p +-12.5 rad, v +-50 rad/s, t +-18 N m, kp 0..500, kd 0..5


def test_zero_command_hand_bytes():
    # p_int = trunc((0 + 12.5) * 65535 / 25) = trunc(32767.5) = 32767 = 0x7FFF
    # v_int = trunc((0 + 50) * 4095 / 100) = trunc(2047.5) = 2047 = 0x7FF; kp_int = kd_int = 0
    # t_int = trunc((0 + 18) * 4095 / 36) = 2047 = 0x7FF
    # bytes: 7F FF | v>>4 = 7F | (v&F)<<4 | kp>>8 = F0 | kp&FF = 00 | kd>>4 = 00 | (kd&F)<<4 | t>>8 = 07 | t&FF = FF
    assert ak.encode_command(AK80_9, 0.0, 0.0, 0.0, 0.0, 0.0) == bytes.fromhex("7FFF7FF0000007FF")


def test_command_hand_bytes():
    # p = 1.0:  trunc(13.5 * 65535 / 25) = trunc(35388.9) = 35388 = 0x8A3C
    # v = -2.0: trunc(48 * 4095 / 100) = trunc(1965.6) = 1965 = 0x7AD
    # kp = 10:  trunc(10 * 4095 / 500) = trunc(81.9) = 81 = 0x051
    # kd = 1.0: trunc(1 * 4095 / 5) = 819 = 0x333
    # t = 3.0:  trunc(21 * 4095 / 36) = trunc(2388.75) = 2388 = 0x954
    # bytes: 8A 3C | 7A | D<<4 | 0 = D0 | 51 | 33 | 3<<4 | 9 = 39 | 54
    assert ak.encode_command(AK80_9, 1.0, -2.0, 10.0, 1.0, 3.0) == bytes.fromhex("8A3C7AD051333954")


def test_command_clamps_to_model_range_and_refuses_nan():
    # v = 999 clamps to +50: v_int = 4095 = 0xFFF; t = -999 clamps to -18: t_int = 0
    data = ak.encode_command(AK80_9, 0.0, 999.0, 0.0, 0.0, -999.0)
    assert data == bytes.fromhex("7FFFFFF000000000")
    with pytest.raises(ValueError):
        ak.encode_command(AK80_9, float("nan"), 0.0, 0.0, 0.0, 0.0)


def test_decode_command_inverts_within_quantisation():
    p, v, kp, kd, t = ak.decode_command(AK80_9, bytes.fromhex("8A3C7AD051333954"))
    # 35388 * 25 / 65535 - 12.5 = 0.99996..; one step is 25 / 65535 = 3.8e-4 rad
    assert p == pytest.approx(35388 * 25 / 65535 - 12.5) and abs(p - 1.0) < 25 / 65535
    assert v == pytest.approx(1965 * 100 / 4095 - 50) and abs(v + 2.0) < 100 / 4095
    assert kp == pytest.approx(81 * 500 / 4095) and kd == pytest.approx(819 * 5 / 4095)
    assert t == pytest.approx(2388 * 36 / 4095 - 18)


def test_reply_hand_bytes():
    # id 1, p_int = 0x8000 = 32768, v_int = 0x80 << 4 | 0x08 >> 4 = 0x800 = 2048, i_int = (0x08 & F) << 8 | 0x00 = 2048
    r = ak.decode_reply(AK80_9, bytes.fromhex("018000800800"))
    assert r.motor_id == 1
    assert r.position == pytest.approx(32768 * 25 / 65535 - 12.5)  # 1.9e-4 rad
    assert r.velocity == pytest.approx(2048 * 100 / 4095 - 50)
    assert r.torque == pytest.approx(2048 * 36 / 4095 - 18)
    assert r.temperature != r.temperature  # 6-byte firmware: no temperature (NaN)
    # 8-byte firmware: byte6 temperature 0x2A = 42 deg C, byte7 error 0
    r8 = ak.decode_reply(AK80_9, bytes.fromhex("0180008008002A00"))
    assert r8.temperature == 42.0 and r8.error == 0
    assert ak.encode_reply(AK80_9, 1, r.position, r.velocity, r.torque) == bytes.fromhex("018000800800")


def test_special_frames_and_bad_dlc():
    assert ak.ENTER_MOTOR_MODE == bytes([0xFF] * 7 + [0xFC])
    assert ak.EXIT_MOTOR_MODE == bytes([0xFF] * 7 + [0xFD])
    assert ak.SET_ZERO == bytes([0xFF] * 7 + [0xFE])
    with pytest.raises(FrameError) as err:
        ak.decode_command(AK80_9, ak.ENTER_MOTOR_MODE)
    assert err.value.reason == "special"
    with pytest.raises(FrameError, match="dlc"):
        ak.decode_command(AK80_9, b"\x00" * 7)
    with pytest.raises(FrameError, match="dlc"):
        ak.decode_reply(AK80_9, b"\x01\x02\x03")
    with pytest.raises(FrameError, match="invalid"):
        ak.decode_reply(AK80_9, bytes.fromhex("01800080080020FF"))  # error code 255 is not defined


def test_models_are_configuration():
    assert {"AK80-9", "AK70-10", "AK10-9"} <= set(ak.AK_MODELS)
    custom = ak.ak_model({"name": "AK80-9-fw2", "p_max": 95.5, "v_max": 30.0, "t_max": 18.0})
    # the same command quantises differently with other ranges: v = 0 -> trunc(30 * 4095 / 60) = 2047 still,
    # p = 1.0 -> trunc(96.5 * 65535 / 191) = trunc(33110.9) = 33110 = 0x8156
    assert ak.encode_command(custom, 1.0, 0.0, 0.0, 0.0, 0.0)[:2] == bytes.fromhex("8156")
    with pytest.raises(InputError, match="unknown AK model"):
        ak.ak_model("AK99-1")
    with pytest.raises(InputError, match="t_max"):
        ak.ak_model({"p_max": 12.5, "v_max": 50.0, "t_max": -1.0})
    with pytest.raises(InputError, match="unknown keys"):
        ak.ak_model({"p_max": 12.5, "v_max": 50.0, "t_max": 18.0, "gear": 9})
