"""Dead reckoning on the real walk (``../shared/data/rtklib_walk``, SOURCE.txt there) through
the deployed profile: nav from the first good fix, also when the fixes carry no HDOP."""

from __future__ import annotations

import pytest

from services.acquisition.walk import walk_gps_messages, walk_imu_messages
from services.dr.base import good_for_origin
from services.dr.settings import DrSettings
from shared import replay
from shared.offline import merge_by_time, run_services
from shared.profile import config_doc, load_profile
from tests.conftest import data_dir

pytestmark = pytest.mark.cost_s(15)

GPS_HOLD_S = 0.3
FIRST_S = 40.0  # the start is what is judged: the origin and the first placed nav


@pytest.fixture(scope="module")
def walk_without_hdop():
    """The walk's IMU and UBX fixes, the fixes without HDOP (NAV-PVT alone, or an
    RTK solution: the receiver's accuracy is all there is), the first ``FIRST_S``
    of them, through attitude, heading and dr of the deployed default profile."""
    folder = data_dir("rtklib_walk")
    imu = walk_imu_messages(folder)
    t_end = imu[0]["t"] + FIRST_S
    imu = [m for m in imu if m["t"] < t_end]
    gps = [dict(m, hdop=None) for m in walk_gps_messages(folder) if m["t"] < t_end]
    doc = config_doc(load_profile("default"))
    runs = run_services(replay.pipelines(doc, ["attitude", "heading", "dr"], "dr"),
                        merge_by_time({"gps": GPS_HOLD_S}, imu=imu, gps=gps))
    return gps, runs["dr"]


def test_nav_from_the_first_good_fix_given_fixes_without_hdop(walk_without_hdop):
    gps, run = walk_without_hdop
    navs = run.of("nav")
    assert navs, "dead reckoning published nothing"
    # the first good fix heard once dr navigates (from its first integrated
    # sample: the attitude has levelled by then) is the origin
    heard = [m for m in gps if m["t"] + GPS_HOLD_S >= navs[0]["t"] and m["fix"] >= 1
             and good_for_origin(m, DrSettings())]
    origin = run.of("nav_origin")
    assert len(origin) == 1
    assert (origin[0]["lat0"], origin[0]["lon0"]) == (heard[0]["lat"], heard[0]["lon"])
    placed = [m for m in navs if m["lat"] is not None]
    assert len(placed) > 0.99 * len(navs)
    assert placed[0]["t"] - navs[0]["t"] < 0.5  # one fix interval (4 Hz) and the hold


def test_origin_fix_judged_by_the_receivers_accuracy_before_hdop():
    s = DrSettings()
    fix = {"fix": 1, "hdop": 9.0, "h_acc_m": 0.02}
    assert good_for_origin(fix, s)  # RTK accuracy whatever the geometry says
    assert not good_for_origin(dict(fix, h_acc_m=50.0), s)
    assert good_for_origin({"fix": 1, "hdop": 1.2}, s)  # NMEA: HDOP alone
    assert not good_for_origin({"fix": 1, "hdop": 6.0, "h_acc_m": None}, s)
