"""launch-configs/gaussloc.launch.py run against a stand-in for ROS 2's `launch` package (not
on PyPI): the command line and environment it gives the node for each launch argument."""

import importlib.util
import sys
import types
from pathlib import Path

import pytest

LAUNCH_FILE = Path(__file__).resolve().parents[2] / "launch-configs" / "gaussloc.launch.py"


class LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


class Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


@pytest.fixture()
def launch_file(monkeypatch):
    launch = types.ModuleType("launch")
    launch.LaunchDescription = Recorded
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = Recorded
    actions.ExecuteProcess = Recorded
    actions.OpaqueFunction = Recorded
    substitutions = types.ModuleType("launch.substitutions")
    substitutions.LaunchConfiguration = LaunchConfiguration
    for name, module in [("launch", launch), ("launch.actions", actions),
                         ("launch.substitutions", substitutions)]:
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("gaussloc_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def node_process(module, **overrides):
    context = {"binary": "gaussloc", "params": "p.yaml", "namespace": "/", "log_level": "info",
               "lifecycle": ""}
    context.update(overrides)
    [process] = module._node(context)
    cmd = [c if isinstance(c, str) else "<substitution>" for c in process.kwargs["cmd"]]
    return cmd, process.kwargs["additional_env"]


def test_a_ros_level_is_the_nodes_log_level(launch_file):
    for level in ["debug", "info", "WARN", "error", "fatal"]:
        cmd, env = node_process(launch_file, log_level=level)
        i = cmd.index("--log-level")
        assert cmd[i + 1] == level and env == {}


def test_anything_else_is_a_rust_log_filter(launch_file):
    cmd, env = node_process(launch_file, log_level="info,gaussloc=debug")
    assert "--log-level" not in cmd
    assert env == {"RUST_LOG": "info,gaussloc=debug"}


def test_lifecycle_only_when_given(launch_file):
    cmd, _ = node_process(launch_file)
    assert not any(c.startswith("lifecycle:=") for c in cmd)
    cmd, _ = node_process(launch_file, lifecycle="true")
    assert cmd[cmd.index("-p") + 1] == "lifecycle:=true"


def test_a_relative_namespace_is_made_fully_qualified(launch_file):
    for given, passed in [("/", "__ns:=/"), ("/chaser", "__ns:=/chaser"), ("chaser", "__ns:=/chaser"),
                          ("", "__ns:=/")]:
        cmd, _ = node_process(launch_file, namespace=given)
        assert cmd[cmd.index("-r") + 1] == passed, given


def test_the_description_declares_every_argument(launch_file):
    description = launch_file.generate_launch_description()
    declared = {a.args[0] for a in description.args[0] if a.args and isinstance(a.args[0], str)}
    assert declared == {"params", "binary", "namespace", "log_level", "lifecycle"}
