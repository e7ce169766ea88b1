"""ROS 2 launch file for the gaussloc node.

    ros2 launch launch-configs/gaussloc.launch.py params:=launch-configs/approach.yaml
    ros2 launch launch-configs/gaussloc.launch.py binary:=/path/to/gaussloc namespace:=/chaser
    ros2 launch launch-configs/gaussloc.launch.py lifecycle:=true   # then: ros2 lifecycle set /gaussloc configure

The node is a plain executable (Rust, ros2-client), started with ExecuteProcess:
``gaussloc node --ros-args --params-file PARAMS -r __ns:=NS --log-level LEVEL [-p lifecycle:=true]``.
``RUST_LOG`` in the environment, when set, is the stderr filter instead of the level.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)


def _node(context):
    """The node's process. ``lifecycle`` is passed only when given, so that a params file's
    ``lifecycle: true`` holds otherwise (``-p`` overrides the file)."""
    # The node, as rcl, takes only a fully qualified namespace; launch_ros's Node makes a
    # relative one (``namespace:=chaser``) absolute, and so does this file.
    namespace = LaunchConfiguration("namespace").perform(context)
    if not namespace.startswith("/"):
        namespace = "/" + namespace
    cmd = [LaunchConfiguration("binary"), "node", "--ros-args",
           "--params-file", LaunchConfiguration("params"),
           "-r", f"__ns:={namespace}"]
    # A ROS level is the node's --log-level (/rosout and stderr); anything else, a RUST_LOG
    # filter as this argument was before (``info,gaussloc=debug``), sets stderr only.
    log_level = LaunchConfiguration("log_level").perform(context)
    env = {}
    if log_level.lower() in ("debug", "info", "warn", "error", "fatal"):
        cmd += ["--log-level", log_level]
    elif log_level:
        env["RUST_LOG"] = log_level
    lifecycle = LaunchConfiguration("lifecycle").perform(context)
    if lifecycle:
        cmd += ["-p", f"lifecycle:={lifecycle}"]
    return [ExecuteProcess(
        cmd=cmd,
        cwd=REPO,
        additional_env=env,
        output="screen",
        emulate_tty=True,
        sigterm_timeout="10",
    )]


def generate_launch_description():
    default_binary = os.path.join(REPO, "target", "release", "gaussloc")
    if not os.path.exists(default_binary):
        default_binary = "gaussloc"  # on PATH
    return LaunchDescription([
        DeclareLaunchArgument(
            "params", default_value=os.path.join(HERE, "default.yaml"),
            description="ROS 2 parameter file (default.yaml, approach.yaml, flyaround.yaml, tumbling.yaml)"),
        DeclareLaunchArgument(
            "binary", default_value=default_binary, description="the gaussloc executable"),
        DeclareLaunchArgument("namespace", default_value="/", description="node namespace"),
        DeclareLaunchArgument(
            "log_level", default_value="info",
            description="the node's --log-level: debug, info, warn, error or fatal (/rosout and "
                        "stderr); anything else is a RUST_LOG filter for stderr (info,gaussloc=debug)"),
        DeclareLaunchArgument(
            "lifecycle", default_value="",
            description="true: a managed (lifecycle) node, driven by `ros2 lifecycle set` or Nav2's "
                        "lifecycle manager (with bond_timeout: 0.0); empty: as the params file says"),
        OpaqueFunction(function=_node),
    ])
