"""Launch the DE actuator emulator in real time: plant, controller and a scenario player.

    ros2 launch deva_ros deva.launch.py                 # fig8 in namespace /deva
    ros2 launch deva_ros deva.launch.py ns:=/deva2 scenario:=fig6

Parameters come from the package's config/plant.yaml and config/controller.yaml (documented
there); pass your own copies with plant_params:=... controller_params:=... . Plant and
controller are managed (lifecycle) nodes started unconfigured (autostart false); this file
steps them as a lifecycle manager does: configure the plant; once it is inactive, activate it;
once it is active, configure the controller, and activate it once that is inactive. Take
them down with ``ros2 lifecycle set /deva/controller deactivate`` (0 V commanded) and
``ros2 lifecycle set /deva/plant deactivate`` (both supplies ramp to 0 V). For a recorded,
self-stopping run or lockstep mode use the ``bringup`` executable instead.
"""

from __future__ import annotations

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition


def _change(node: LifecycleNode, transition: int) -> EmitEvent:
    return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                       transition_id=transition))  # fmt: skip


def _then(node: LifecycleNode, start: str, goal: str, action: EmitEvent) -> RegisterEventHandler:
    """``action`` once ``node`` went from ``start`` to ``goal`` (only the bring-up's: a later
    deactivate, inactive again, starts nothing)."""
    return RegisterEventHandler(OnStateTransition(target_lifecycle_node=node, start_state=start,
                                                  goal_state=goal, entities=[action]))  # fmt: skip


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory("deva_ros")) / "config"
    ns = LaunchConfiguration("ns")
    args = [
        DeclareLaunchArgument("ns", default_value="/deva", description="namespace"),
        DeclareLaunchArgument("scenario", default_value="fig8", description="scenario"),
        DeclareLaunchArgument("plant_params", default_value=str(config / "plant.yaml")),
        DeclareLaunchArgument("controller_params", default_value=str(config / "controller.yaml")),
    ]
    managed = {"autostart": False}
    plant = LifecycleNode(
        package="deva_ros",
        executable="plant",
        name="plant",
        namespace=ns,
        output="screen",
        parameters=[LaunchConfiguration("plant_params"), managed],
    )
    controller = LifecycleNode(
        package="deva_ros",
        executable="controller",
        name="controller",
        namespace=ns,
        output="screen",
        parameters=[LaunchConfiguration("controller_params"), managed],
    )
    reference = Node(package="deva_ros", executable="reference", namespace=ns, output="screen",
                     parameters=[{"scenario": LaunchConfiguration("scenario")}])  # fmt: skip
    steps = [  # configure plant -> activate plant -> configure controller -> activate it
        _then(plant, "configuring", "inactive", _change(plant, Transition.TRANSITION_ACTIVATE)),
        _then(plant, "activating", "active",
              _change(controller, Transition.TRANSITION_CONFIGURE)),
        _then(controller, "configuring", "inactive",
              _change(controller, Transition.TRANSITION_ACTIVATE)),
    ]  # fmt: skip
    return LaunchDescription([
        *args, *steps, plant, controller, reference,
        _change(plant, Transition.TRANSITION_CONFIGURE),
    ])  # fmt: skip
