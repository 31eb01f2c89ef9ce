"""dsim's argument and input checks (no processes started)."""
import os
import pytest

from destruction_sim.cli import dsim


def test_unknown_scene_names_the_built_in_ones():
    with pytest.raises(dsim.CliError, match=r"unknown scene 'wal_ball'.*wall_ball"):
        dsim.resolve_scene("wal_ball")


def test_missing_scene_file(tmp_path):
    with pytest.raises(dsim.CliError, match="does not exist"):
        dsim.resolve_scene(str(tmp_path / "nope.yaml"))


def test_built_in_scene_resolves():
    assert dsim.resolve_scene("wall_ball").name == "wall_ball.yaml"


def test_output_dir_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(dsim.CliError, match="not writable"):
        dsim.check_out_dir(f / "run")


def test_existing_bag_is_never_overwritten(tmp_path):
    (tmp_path / "bag").mkdir()
    with pytest.raises(dsim.CliError, match="already exists"):
        dsim.check_out_dir(tmp_path)


def test_frames_must_be_positive(capsys):
    assert dsim.main(["run", "--frames", "0"]) == 2
    assert "--frames must be >= 1" in capsys.readouterr().err


def test_recorded_topics_are_the_table_topics_of_the_started_nodes():
    t = dsim.recorded_topics(["edem_node"])
    assert "/edem/element_states" in t and "/clock" in t and "/dust/grid" not in t
    assert "/pipeline/ack" not in t


def test_warm_runs_to_the_first_fracture_and_says_when_there_is_none(capsys):
    """dsim warm (setup.sh's kernel-cache step): the fragile ball scene until an element
    has fractured and its debris has been stepped; an exit status 2 that names the scene
    when no element fractures in the frames allowed, or the scene does not exist."""
    from destruction_sim.cli.warm import warm
    import io
    out = io.StringIO()
    frames = warm(max_frames=120, out=out)
    assert 1 < frames <= 121 and "elements fractured" in out.getvalue()
    assert "renderer's vertex-cache kernel" in out.getvalue()      # render_node's first frame compiles nothing
    assert "scene building" in out.getvalue()                       # with the scene cache off,
    assert os.environ.get("DSIM_CACHE_DIR") != "off"                # and the setting restored after
    capsys.readouterr()
    assert dsim.main(["warm", "--max-frames", "1"]) == 2
    assert "no element of fragile_wall_ball fractured in 1 frames" in capsys.readouterr().err
    assert dsim.main(["warm", "--scene", "wal_ball"]) == 2
    assert "unknown scene 'wal_ball'" in capsys.readouterr().err


def _options(ap):
    import argparse
    for a in ap._actions:                          # argparse keeps no public list
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                for sub_name, act in _options(sp):
                    yield f"{name} {sub_name}", act
        elif not isinstance(a, argparse._HelpAction):
            yield (a.option_strings or [a.dest])[0], a


def test_every_option_has_a_help_text():
    import argparse
    missing = [name for name, a in _options(dsim.parser())
               if a.help is None or (a.help != argparse.SUPPRESS and not a.help.strip())]
    assert missing == []


def test_play_options_reach_the_player():
    """dsim play's options become the bag_player parameters of the same meaning."""
    args = dsim.parser().parse_args(["play", "b", "--delay", "1.5", "--no-wait-for-match",
                                     "--match-timeout", "3", "--wait-for-all-acked", "7"])
    assert (args.delay, args.wait_for_match, args.match_timeout, args.wait_for_all_acked) == (1.5, False, 3.0, 7.0)
    assert dsim.parser().parse_args(["play", "b"]).wait_for_match is True


@pytest.mark.parametrize("flag, param", [([], "publish_velocities:=false"),
                                         (["--element-velocities"], "publish_velocities:=true"),
                                         ([], "wait_for_subscribers:=0"),
                                         (["--wait-for-subscribers", "2"], "wait_for_subscribers:=2")])
def test_run_flags_reach_edem_node(tmp_path, flag, param):
    class Launcher:                                 # records the command lines, starts nothing
        def __init__(self):
            self.cmds = {}

        def add(self, name, executable, ros_args=None, netns=None, stdout_pipe=False):
            self.cmds[name] = list(ros_args or [])
            return name

    args = dsim.parser().parse_args(["run", *flag])
    la = Launcher()
    dsim._add_nodes(la, args, (tmp_path / "s.yaml", tmp_path, tmp_path), ("offline", 3, 60.0),
                    (["debris_node"], ["/debris_node"]), lambda n: None, ["/edem/element_states"])
    assert param in la.cmds["edem_node"]


def test_wait_for_subscribers_must_be_a_count(capsys):
    assert dsim.main(["run", "--wait-for-subscribers", "-1"]) == 2
    assert "--wait-for-subscribers -1: must be 0 .. 1000" in capsys.readouterr().err
