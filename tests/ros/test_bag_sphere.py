"""A sphere control run recorded to a bag: read back by mcap + mcap_ros2, plotted paper-style."""
import os
import signal

import pytest

import rclpy  # noqa: F401  (ROS is no option here: a missing rclpy fails the suite)
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from ros_helpers import wait_until  # noqa: E402
from test_bag import recorder_args  # noqa: E402

from kickcatch_ros.bag import Bag  # noqa: E402
from kickcatch_ros.bag.plot import plot_bag  # noqa: E402
from kickcatch_ros.launch import Graph  # noqa: E402
from kickcatch_ros.sphere import control_experiments as ce  # noqa: E402
from kickcatch_ros.sphere.params import load_sphere  # noqa: E402

pytestmark = pytest.mark.ros
TOPICS = ("/clock", "/sphere/normal", "/sphere/controller/kick", "/sphere/cmd/pulse_program",
          "/sphere/reference")


def test_recorded_sphere_run_decodes_independently_and_plots(tmp_path):
    from kickcatch_ros.ros.sphere_graph_run import run_graph
    table = str(ce.control_table(load_sphere(), "setpoint"))
    spec = ce.RunSpec("extended", "extended", 0.05, 12.0, 1.5, table=table)
    with Graph(dict(os.environ), echo=False) as g:
        rec = g.start("recorder", "recorder", recorder_args(tmp_path / "bag",
                                                            topics=",".join(TOPICS)))
        assert wait_until(lambda: any("recording into" in ln for ln in rec.lines), 60.0)
        def recorder_matched_the_controller():
            assert wait_until(lambda: all(any(f"matched {t}" in ln for ln in rec.lines) for t in
                                          ("/sphere/controller/kick", "/sphere/reference")),
                              60.0), rec.lines[-8:]

        def recorder_matched_the_plant():
            # plant time starts with the reference: the recorder must meet /clock and the
            # plant's streams first (discovery takes up to ~2 s on a loaded machine)
            assert wait_until(lambda: all(any(f"matched {t}" in ln for ln in rec.lines) for t in
                                          ("/clock", "/sphere/normal")), 60.0), rec.lines[-8:]

        run = run_graph(spec, dict(os.environ), before_plant=recorder_matched_the_controller,
                        before_start=recorder_matched_the_plant)
        os.killpg(rec.proc.pid, signal.SIGINT)
        assert rec.proc.wait(30) == 0, rec.lines[-10:]
    bag = Bag(tmp_path / "bag")
    counts = {}
    for f in sorted((tmp_path / "bag").glob("*.mcap")):
        with f.open("rb") as fh:
            for schema, channel, _, decoded in make_reader(
                    fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                assert schema.encoding == "ros2msg" and decoded is not None
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts == bag.counts()
    kicks = [bag.decode(m) for m in bag.messages(["/sphere/controller/kick"])]
    kicks = [k for k in kicks if k.kick]
    assert len(kicks) == len(run["kicks"]) >= 3       # recorded everything the probe saw
    assert [k.action for k in kicks] == [k["action"] for k in run["kicks"]]
    figs = plot_bag(bag, tmp_path / "figs")
    assert figs["sphere"]["status"] == "plotted" and figs["sphere"]["kicks"] == len(kicks)
    assert figs["sphere"]["samples"] > 1000 and (tmp_path / "figs" / "sphere.png").is_file()
