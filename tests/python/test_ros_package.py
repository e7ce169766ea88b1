"""The interface package `msg/` (gaussloc_msgs) as ROS 2's own build tooling reads it.

No ROS 2 installation is reachable here, so `colcon build` (which needs ament_cmake and the
rosidl generators) cannot run; what can, from the package registries, is the front half of it:
catkin_pkg — the parser colcon and rosdep use — validates `package.xml` against format 3, and
colcon itself (colcon-core + colcon-ros) discovers the package and classifies it as
`ros.ament_cmake`, as `colcon build` would before invoking CMake. The rosidl field grammar of
the `.msg` files is checked by rosbags (tests/python/make_cdr_fixtures.py) and their text
against the Rust definitions by `tests/msgs.rs`.
"""

import re
import subprocess
import sys
from pathlib import Path

from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "msg"


def test_package_xml_is_valid_format_3():
    pkg = parse_package(str(PKG / "package.xml"))
    pkg.validate()  # raises InvalidPackage on any violation of the format-3 schema rules
    assert pkg.name == "gaussloc_msgs"
    assert pkg.package_format == 3
    assert pkg.get_build_type() == "ament_cmake"
    assert "rosidl_interface_packages" in [g.name for g in pkg.member_of_groups]
    build_tools = {d.name for d in pkg.buildtool_depends}
    assert {"ament_cmake", "rosidl_default_generators"} <= build_tools
    assert "rosidl_default_runtime" in {d.name for d in pkg.exec_depends}


def test_cmakelists_agrees_with_package_xml_and_msg_files():
    pkg = parse_package(str(PKG / "package.xml"))
    cmake = (PKG / "CMakeLists.txt").read_text()
    declared = {d.name for d in pkg.build_depends + pkg.buildtool_depends}
    found = set(re.findall(r"find_package\((\w+)", cmake))
    assert found <= declared, f"find_package without a package.xml dependency: {found - declared}"
    interfaces = set(re.findall(r'"(msg/\w+\.msg)"', cmake))
    on_disk = {f"msg/{p.name}" for p in (PKG / "msg").glob("*.msg")}
    assert interfaces == on_disk, "rosidl_generate_interfaces must list every .msg file"
    deps = re.search(r"DEPENDENCIES([^)]*)\)", cmake).group(1).split()
    # Each interface dependency is a package.xml dependency, and each package a .msg file
    # uses (`pkg/Type` fields) is an interface dependency.
    assert set(deps) <= {d.name for d in pkg.build_depends}
    used = set()
    for f in (PKG / "msg").glob("*.msg"):
        for line in f.read_text().splitlines():
            m = re.match(r"\s*(\w+)/\w+", line)
            if m:
                used.add(m.group(1))
    assert "std_msgs" in used
    assert used <= set(deps), f"fields from packages not in DEPENDENCIES: {used - set(deps)}"


def test_colcon_discovers_an_ament_cmake_package(tmp_path):
    colcon = Path(sys.executable).parent / "colcon"
    out = subprocess.run(
        [str(colcon), "--log-base", str(tmp_path / "log"), "list", "--base-paths", str(PKG)],
        capture_output=True, text=True, check=True, cwd=tmp_path,
    ).stdout.split("\n")
    rows = [line.split("\t") for line in out if line.strip()]
    assert rows == [["gaussloc_msgs", str(PKG), "(ros.ament_cmake)"]], rows
    info = subprocess.run(
        [str(colcon), "--log-base", str(tmp_path / "log"), "info", "--base-paths", str(PKG)],
        capture_output=True, text=True, check=True, cwd=tmp_path,
    ).stdout
    assert "rosidl_default_generators" in info and "rosidl_default_runtime" in info
