"""Launch the DE actuator emulator in real time: plant, controller and a scenario player.

    ros2 launch deva_ros deva.launch.py                 # fig8 in namespace /deva
    ros2 launch deva_ros deva.launch.py ns:=/deva2 scenario:=fig6

Parameters come from the package's config/plant.yaml and config/controller.yaml (documented
there); pass your own copies with plant_params:=... controller_params:=... . For a recorded,
self-stopping run or lockstep mode use the ``bringup`` executable instead.
"""

from __future__ import annotations

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory("deva_ros")) / "config"
    ns = LaunchConfiguration("ns")
    args = [
        DeclareLaunchArgument("ns", default_value="/deva", description="namespace"),
        DeclareLaunchArgument("scenario", default_value="fig8", description="scenario"),
        DeclareLaunchArgument("plant_params", default_value=str(config / "plant.yaml")),
        DeclareLaunchArgument("controller_params", default_value=str(config / "controller.yaml")),
    ]
    nodes = [
        Node(package="deva_ros", executable="plant", namespace=ns, output="screen",
             parameters=[LaunchConfiguration("plant_params")]),
        Node(package="deva_ros", executable="controller", namespace=ns, output="screen",
             parameters=[LaunchConfiguration("controller_params")]),
        Node(package="deva_ros", executable="reference", namespace=ns, output="screen",
             parameters=[{"scenario": LaunchConfiguration("scenario")}]),
    ]  # fmt: skip
    return LaunchDescription([*args, *nodes])
