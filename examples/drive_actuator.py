"""Drive the DE actuator from your own node: set the impedance, command a setpoint, push."""

import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint


def main() -> None:
    rclpy.init()
    node = rclpy.create_node("my_robot")
    latched = QoSProfile(
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    impedance = node.create_publisher(Float64MultiArray, "/deva/impedance", latched)
    reference = node.create_publisher(JointTrajectory, "/deva/reference", latched)
    push = node.create_publisher(WrenchStamped, "/deva/external_force", 10)
    positions: list[float] = []
    node.create_subscription(
        JointState, "/deva/joint_states", lambda m: positions.append(m.position[0]),
        qos_profile_sensor_data,
    )  # fmt: skip
    controlling: list[bool] = []  # the controller reports once per control period
    node.create_subscription(
        JointState, "/deva/controller_state", lambda m: controlling.append(True), 10
    )

    impedance.publish(Float64MultiArray(data=[40.0, 10.0]))  # S_d [N/m], b [N s/m]
    setpoint = JointTrajectoryPoint(positions=[0.002])  # delta_d = 2 mm
    reference.publish(JointTrajectory(joint_names=["deva_output"], points=[setpoint]))
    force = WrenchStamped()
    force.wrench.force.z = 0.04  # N, pushes delta positive; the load cell sees it

    while not (positions and controlling):  # wait for the actuator and its controller
        rclpy.spin_once(node, timeout_sec=0.1)
    end = node.get_clock().now().nanoseconds + 4_000_000_000  # then push for 4 s
    while node.get_clock().now().nanoseconds < end:
        push.publish(force)
        rclpy.spin_once(node, timeout_sec=0.01)
    print(f"delta = {positions[-1] * 1e3:.3f} mm (expected 2 + 0.04 / 40 = 3 mm)")
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
