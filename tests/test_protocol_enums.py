"""host.protocol.enums is the DBC's value tables, and so are the firmware's C enums.

The Python enums are built from ``protocol/softloop.dbc`` at import; these tests read the
``VAL_`` lines of the DBC text themselves (not through cantools) and the C headers of the
firmware, so that the host, the DBC and the firmware cannot drift apart unnoticed. (The C side
includes cantools' generated ``softloop_dbc.h`` for message layouts and its ``*_CHOICE`` macros,
but its own enums -- ``sl_state_t``, ``sl_fault_t``, ... -- are written by hand; the firmware
checks a few values with static asserts, this test checks every name and value.)
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from host.protocol import enums
from host.protocol.dbc import DBC_PATH, REPO_ROOT, load_db

FW = REPO_ROOT / "firmware" / "src"


def _dbc_val_tables() -> dict[tuple[str, str], dict[int, str]]:
    """``{(message, signal): {value: name}}`` from the DBC's VAL_ lines, parsed here."""
    text = DBC_PATH.read_text()
    msg_names = {int(i): n for i, n in re.findall(r"^BO_ (\d+) (\w+):", text, re.M)}
    out = {}
    for frame_id, sig, body in re.findall(r"^VAL_ (\d+) (\w+) (.*?);\s*$", text, re.M):
        pairs = re.findall(r'(\d+) "([^"]*)"', body)
        assert pairs, f"VAL_ {frame_id} {sig}: no value"
        out[(msg_names[int(frame_id)], sig)] = {int(v): n for v, n in pairs}
    return out


VAL = _dbc_val_tables()


def _table(e) -> dict[int, str]:
    return {int(m): m.name for m in e}


def test_every_dbc_value_table_is_an_enum():
    covered = {v: k for k, v in enums.TABLES.items()}
    for key, table in VAL.items():
        cls = covered.get(key) or enums.SAME_AS.get(key)
        assert cls is not None, f"the DBC's value table {key[0]}.{key[1]} has no enum in host.protocol.enums"
        assert table == _table(getattr(enums, cls)), key
    for cls, key in enums.TABLES.items():
        assert key in VAL, f"{cls}: the DBC has no value table {key}"
    for key in enums.SAME_AS:
        assert key in VAL, f"SAME_AS: the DBC has no value table {key}"


@pytest.mark.parametrize("cls", sorted(enums.TABLES))
def test_enum_names_and_values_are_the_val_table(cls):
    e = getattr(enums, cls)
    message, signal = enums.TABLES[cls]
    assert _table(e) == VAL[(message, signal)]
    assert list(int(m) for m in e) == sorted(VAL[(message, signal)])  # value order
    # the cantools view (what the codec decodes with) agrees with the text
    sig = load_db().get_message_by_name(message).get_signal_by_name(signal)
    assert {int(v): str(n) for v, n in sig.choices.items()} == VAL[(message, signal)]


def test_helpers():
    State, Fault = enums.State, enums.Fault
    assert State(4) is State.FAULT and State.FAULT == 4 and State.FAULT.name == "FAULT"
    assert enums.name_of(State, 99) == "STATE_99"
    assert enums.name_of(State, 99, "?") == "?"
    assert enums.names(State)[int(State.PREDICTIVE)] == "PREDICTIVE"
    assert enums.fault_bit(Fault.OVERPRESSURE) == 1
    assert enums.faults_in(enums.fault_bit(Fault.SENSOR_RANGE) | enums.fault_bit(Fault.SOLVER)) == [
        Fault.SENSOR_RANGE, Fault.SOLVER]
    with pytest.raises(KeyError, match="no signal"):
        enums.value_table("FW_HEARTBEAT", "NO_SUCH")
    with pytest.raises(KeyError, match="no value table"):
        enums.value_table("FW_HEARTBEAT", "SEQ")


def test_firmware_link_tables_are_the_enums():
    """The public tables of host.target.firmware (kept for their callers) come from the enums."""
    from host.target import firmware as f

    assert f.STATES == tuple(VAL[("FW_HEARTBEAT", "STATE")][i] for i in range(len(f.STATES)))
    assert sorted(VAL[("FW_HEARTBEAT", "STATE")]) == list(range(len(f.STATES)))
    assert f.FAULT_NAMES == VAL[("FAULT", "CODE")]
    assert f.SOLVER_STATUS == tuple(VAL[("SOLVER_STATUS", "STATUS")].values())
    assert f.PARAM_STATUS == tuple(VAL[("PARAM_VALUE", "STATUS")].values())
    modes = {n: v for v, n in VAL[("MODE_CMD", "MODE")].items()}
    assert f.MODES == {"idle": modes["IDLE"], "vent": modes["VENT"], "pressure": modes["PRESSURE"],
                       "clear": modes["CLEAR_FAULT"], "predictive": modes["PREDICTIVE"],
                       "position": modes["PRESSURE"]}


# ---------------------------------------------------------------------------- the firmware's C


def _strip_comments(src: str) -> str:
    return re.sub(r"/\*.*?\*/|//[^\n]*", "", src, flags=re.S)


def _c_enum(header: Path, type_name: str) -> dict[str, int]:
    """``{NAME: value}`` of ``typedef enum { ... } type_name;`` in a C header (implicit values
    counted as C does)."""
    src = _strip_comments(header.read_text())
    m = re.search(r"typedef\s+enum\s*\{([^}]*)\}\s*" + re.escape(type_name) + r"\s*;", src)
    assert m, f"{header}: no typedef enum {type_name}"
    out, nxt = {}, 0
    for item in m.group(1).split(","):
        item = item.strip()
        if not item:
            continue
        name, _, value = (p.strip() for p in item.partition("="))
        nxt = int(value.rstrip("uU"), 0) if value else nxt
        out[name] = nxt
        nxt += 1
    return out


def _strip(enum: dict[str, int], prefix: str, drop=()) -> dict[int, str]:
    out = {}
    for name, v in enum.items():
        assert name.startswith(prefix), name
        short = name[len(prefix):]
        if short not in drop:
            out[v] = short
    return out


# (header, C type, prefix, entries that are no DBC value, the DBC table)
C_ENUMS = [
    ("core/supervisor.h", "sl_state_t", "SL_STATE_", ("COUNT",), ("FW_HEARTBEAT", "STATE")),
    ("core/supervisor.h", "sl_fault_t", "SL_FAULT_", ("NONE", "COUNT"), ("FAULT", "CODE")),
    ("predict/predictor.h", "sl_pred_status_t", "SL_PRED_", ("STATUS_COUNT",), ("SOLVER_STATUS", "STATUS")),
    ("core/params.h", "sl_param_status_t", "SL_PARAM_", (), ("PARAM_VALUE", "STATUS")),
    ("core/imu.h", "sl_imu_kind_t", "SL_IMU_", (), ("HIL_IMU", "KIND")),
    ("core/imu.h", "sl_imu_status_t", "SL_IMU_", (), ("IMU_TELEMETRY", "STATUS")),
]


@pytest.mark.parametrize("header,ctype,prefix,drop,key", C_ENUMS, ids=[c[1] for c in C_ENUMS])
def test_firmware_c_enum_is_the_val_table(header, ctype, prefix, drop, key):
    got = _strip(_c_enum(FW / header, ctype), prefix, drop)
    assert got == VAL[key], f"{header} {ctype} differs from the DBC's {key[0]}.{key[1]}"


def test_firmware_sl_err_t_is_solver_status_error():
    e = _c_enum(FW / "core" / "sl_error.h", "sl_err_t")
    got = {v: ("OK" if n == "SL_OK" else n[len("SL_ERR_"):]) for n, v in e.items() if n != "SL_ERR_COUNT"}
    assert got == VAL[("SOLVER_STATUS", "ERROR")]
    assert e["SL_ERR_COUNT"] == len(VAL[("SOLVER_STATUS", "ERROR")])


def test_firmware_qp_status_is_the_head_of_solver_status():
    """The QP solver's status is passed on as SOLVER_STATUS.STATUS: same names, same values."""
    qp = _strip(_c_enum(FW / "predict" / "qp.h", "sl_qp_status_t"), "SL_QP_", ("STATUS_COUNT",))
    status = VAL[("SOLVER_STATUS", "STATUS")]
    assert qp == {v: status[v] for v in qp}


def _c_string_array(src: str, name: str) -> list[str]:
    m = re.search(re.escape(name) + r"\[\]\s*=\s*\{([^}]*)\}", _strip_comments(src))
    assert m, name
    return re.findall(r'"([^"]*)"', m.group(1))


def test_firmware_state_and_fault_name_tables():
    src = (FW / "core" / "supervisor.c").read_text()
    states = VAL[("FW_HEARTBEAT", "STATE")]
    assert _c_string_array(src, "k_state_names") == [states[i] for i in range(len(states))]
    faults = VAL[("FAULT", "CODE")]
    assert _c_string_array(src, "k_fault_names") == ["NONE"] + [faults[i] for i in range(1, len(faults) + 1)]


def test_firmware_param_table_is_the_param_id_table():
    """firmware/src/core/params.c's k_params, indexed by id, names the DBC's PARAM_SET.ID table."""
    src = _strip_comments((FW / "core" / "params.c").read_text())
    macros = dict(re.findall(r'#define (\w+)\(c\)\s*\{\s*"(\w+)"\s*#c', src))
    body = re.search(r"k_params\[SL_PARAM_COUNT\]\s*=\s*\{(.*?)\n\};", src, re.S).group(1)
    names = []
    for lit, mac, arg in re.findall(r'\{\s*"(\w+)"|\b([A-Z]{2,4})\((\d+)\)', body):
        names.append(lit if lit else macros[mac] + arg)
    ids = VAL[("PARAM_SET", "ID")]
    assert names == [ids[i] for i in range(len(ids))]
    count = re.search(r"#define SL_PARAM_COUNT (\d+)u", (FW / "core" / "params.h").read_text())
    assert int(count.group(1)) == len(ids)


def test_firmware_model_kind_defines():
    kinds = {n: v for v, n in VAL[("MODEL_INFO", "KIND")].items()}
    src = (FW / "models" / "default_deepc.h").read_text()
    for name in ("DEEPC", "ROM_MPC"):
        m = re.search(rf"#define SL_MODEL_KIND_{name} (\d+)u", src)
        assert m and int(m.group(1)) == kinds[name], name
