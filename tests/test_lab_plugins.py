"""A user's sensor through the ``fesknee.sensors`` entry-point group: a throw-away distribution outside the
repository, found on ``sys.path`` by its ``*.dist-info`` as an installed package is, used by ``fesknee run``."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np

from fesknee.lab.recording import read_recording

FESKNEE = os.path.join(os.path.dirname(sys.executable), "fesknee")

PLUGIN = '''
"""A knee angle that moves at a known rate: what a user's adapter (a vendor's SDK) looks like."""
import time

from fesknee.lab.sensors import Sample, StreamSensor


class Ramp(StreamSensor):
    name = "ramp"

    def __init__(self, start_deg, rate_deg_s, spec):
        super().__init__(spec=spec)
        self.start_deg, self.rate_deg_s = start_deg, rate_deg_s

    def poll(self):
        now = time.monotonic()
        return [Sample(now, self.start_deg + self.rate_deg_s * (now - self.epoch))]


def factory(target, rate="-10"):
    """``ramp:START_DEG?rate=DEG_PER_S``."""
    return Ramp(float(target), float(rate), f"ramp:{target}")
'''


def install_plugin(root):
    """The distribution ``fesknee-test-plugin`` as pip would leave it in site-packages."""
    (root / "fesknee_test_plugin").mkdir()
    (root / "fesknee_test_plugin" / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    info = root / "fesknee_test_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fesknee-test-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[fesknee.sensors]\nramp = fesknee_test_plugin:factory\n")
    (info / "RECORD").write_text("")


def fesknee(site, *args):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([FESKNEE, *args], capture_output=True, text=True, env=env, timeout=120)


def test_a_sensor_plugin_is_listed_and_drives_fesknee_run(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    install_plugin(site)
    p = fesknee(site, "run", "--controller", "pid", "--sensor", "nope:1", "--duration-s", "1")
    assert p.returncode == 2 and "ramp" in p.stderr  # every command lists the plugin's scheme
    out = tmp_path / "run"
    p = fesknee(
        site,
        "run",
        "--controller",
        "pid",
        "--sensor",
        "ramp:80?rate=-10",
        "--duration-s",
        "1.5",
        "--reference",
        "60",
        "--out",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    df = read_recording(out)
    got = df[np.isfinite(df.sample_time_s)]
    assert len(got) >= 0.9 * len(df) >= 0.9 * 100
    # each recorded angle is the plugin's value at the sample's own time (loop clock)
    assert np.allclose(got.sensor_raw, 80.0 - 10.0 * got.sample_time_s, rtol=0, atol=1e-9)
    assert np.allclose(got.theta_deg, got.sensor_raw, rtol=0, atol=1e-12)  # no calibration: fesknee degrees
    assert got.theta_deg.iloc[-1] < 66.0  # it moved as the plugin said (about 15 deg in 1.5 s)


def test_without_the_distribution_the_scheme_is_unknown(tmp_path):
    p = fesknee(tmp_path, "run", "--controller", "pid", "--sensor", "ramp:80", "--duration-s", "1")
    assert p.returncode == 2 and "unknown sensor 'ramp'" in p.stderr
