"""The whole simulated packing cell on a full ROS 2 install (ros2 launch bpp_sim cell.launch.py).

Starts the cell (PyBullet, arm mode), the arm, the agent and the conveyor, each its own process,
with the same parameters `bpp demo` gives them. For the lab cell, leave out cell_node and
conveyor_node and remap the agent and arm to the UR driver and the camera (docs/graph.md).

    ros2 launch bpp_sim cell.launch.py sequence_file:=/path/seq.json policy:=dbl
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    args = {
        'sequence_file': ('', 'JSON or CSV sequence; empty: generate from dataset and seed'),
        'dataset': ('metric-cut', 'dataset generator used when sequence_file is empty'),
        'seed': ('7', 'seed of the generated sequence'),
        'policy': ('dqn', 'dqn (the shipped checkpoint of the grid) or a heuristic name'),
        'checkpoint': ('', 'DQN checkpoint (empty: the shipped one)'),
        'time_scale': ('1.0', 'simulated seconds per wall second'),
        'stop_on_no_fit': ('true', 'end the feed at the first box that fits nowhere'),
    }
    cfg = {name: LaunchConfiguration(name) for name in args}
    container = [1.2, 0.8, 0.8]
    return LaunchDescription([
        *[DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in args.items()],
        Node(package='bpp_sim', executable='cell_node', name='cell_node', output='screen',
             parameters=[{'container_size': container, 'time_scale': cfg['time_scale']}]),
        Node(package='bpp_arm', executable='arm_node', name='arm_node', output='screen'),
        Node(package='bpp_agent', executable='agent_node', name='agent_node', output='screen',
             parameters=[{'policy': cfg['policy'], 'checkpoint': cfg['checkpoint'],
                          'container_size': container}]),
        Node(package='bpp_sim', executable='conveyor_node', name='conveyor_node',
             output='screen',
             parameters=[{'sequence_file': cfg['sequence_file'], 'dataset': cfg['dataset'],
                          'seed': cfg['seed'], 'stop_on_no_fit': cfg['stop_on_no_fit']}]),
    ])
