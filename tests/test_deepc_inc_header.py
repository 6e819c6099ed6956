"""The offset-free (incremental) DeePC test header of firmware/tests/test_deepc_inc_fw.cpp:
firmware/tests/models/test_deepc_inc_small.h is what gen_test_deepc_inc_small.py generates now,
and host.target.flash.read_header accepts it (incremental 1) and refuses copies with the flag
or F_prev edited out."""
from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.target.flash import FlashError, read_header

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "firmware" / "tests" / "models"
GEN = MODELS / "gen_test_deepc_inc_small.py"
HEADER = MODELS / "test_deepc_inc_small.h"
FLAG_LINE = re.compile(r"^#define SL_MODEL_DEEPC_INCREMENTAL .*\n", re.M)
F_PREV_BLOCK = re.compile(r"^static SL_MODEL_CONST float sl_model_F_prev\[.*?^\};.*?\n", re.M | re.S)


@pytest.fixture(scope="module")
def gen():
    spec = importlib.util.spec_from_file_location("gen_test_deepc_inc_small", GEN)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_header_is_reproducible(gen):
    p = subprocess.run([sys.executable, str(GEN), "--check"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert "up to date" in p.stdout
    text, s = gen.render()
    assert text == HEADER.read_text()
    ok, msg = gen.check()
    assert ok, msg
    assert read_header(HEADER).hash_hex == s["hash"]
    assert s["dims"]["incremental"] == 1


def test_check_reports_a_stale_header(gen, tmp_path, monkeypatch):
    stale = tmp_path / "test_deepc_inc_small.h"
    stale.write_text(HEADER.read_text().replace("-23.8641491f", "-23.8651491f"))
    monkeypatch.setattr(gen, "HEADER", stale)
    ok, msg = gen.check()
    assert not ok and "differs" in msg
    assert gen.main(["--check"]) == 1


def test_read_header_accepts_the_incremental_header():
    hdr = read_header(HEADER)
    d = hdr.dims
    assert d["incremental"] == 1
    assert (d["nu"], d["ny"], d["nx"], d["t_ini"], d["horizon"], d["qp_n"], d["qp_m"]) == (1, 2, 0, 3, 4, 4, 4)
    assert d["nz_ini"] == 9
    assert hdr.kind == 1
    assert set(hdr.arrays) == {"H", "F_ini", "F_ref", "F_prev", "A_con", "u_min", "u_max", "du_max"}
    assert hdr.arrays["F_prev"].shape == (4,)
    # a rest is a rest at any operating point: H 1 + F_prev = 0 (NU 1)
    H = hdr.arrays["H"].astype(float).reshape(4, 4)
    np.testing.assert_allclose(H.sum(axis=1), -hdr.arrays["F_prev"].astype(float), rtol=1e-5, atol=1e-6)


def _copy(tmp_path, text: str) -> Path:
    out = tmp_path / "edited.h"
    out.write_text(text)
    return out


def test_read_header_refuses_it_without_f_prev(tmp_path):
    text = HEADER.read_text()
    edited, n = F_PREV_BLOCK.subn("", text)
    assert n == 1 and "sl_model_F_prev" not in edited
    with pytest.raises(FlashError, match="F_prev"):
        read_header(_copy(tmp_path, edited))


def test_read_header_refuses_it_without_the_incremental_flag(tmp_path):
    text = HEADER.read_text()
    edited, n = FLAG_LINE.subn("", text)
    assert n == 1 and "SL_MODEL_DEEPC_INCREMENTAL" not in edited
    with pytest.raises(FlashError, match="SL_MODEL_DEEPC_INCREMENTAL is not defined"):
        read_header(_copy(tmp_path, edited))


def test_read_header_refuses_it_as_a_plain_deepc_header(tmp_path):
    # both removed: it parses as the paper's DeePC, but the hash covers INCREMENTAL and F_prev
    edited = F_PREV_BLOCK.sub("", FLAG_LINE.sub("", HEADER.read_text()))
    with pytest.raises(FlashError, match="(?i)hash"):
        read_header(_copy(tmp_path, edited))


def test_read_header_refuses_a_flag_other_than_one_and_an_edited_f_prev(tmp_path):
    text = HEADER.read_text()
    two = FLAG_LINE.sub("#define SL_MODEL_DEEPC_INCREMENTAL 2u\n", text)
    with pytest.raises(FlashError, match="SL_MODEL_DEEPC_INCREMENTAL = 2"):
        read_header(_copy(tmp_path, two))
    edited = text.replace("-23.8641491f", "-23.8651491f")
    assert edited != text
    with pytest.raises(FlashError, match="(?i)hash"):
        read_header(_copy(tmp_path, edited))
