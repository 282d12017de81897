"""The whole simulated packing cell on a full ROS 2 install (ros2 launch bpp_sim cell.launch.py).

Starts the cell (PyBullet, arm mode), the arm, the agent and the conveyor, each its own process,
with the same parameters `bpp demo` gives them: the cell publishes /clock and the others run
with use_sim_time. For the lab cell, leave out cell_node and conveyor_node, run the agent and
the arm with use_sim_time false and remap them to the UR driver and the camera (docs/graph.md).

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
        'policy': ('ppo', 'ppo or dqn (the shipped checkpoint trained for the cell) or a '
                          'heuristic name'),
        'checkpoint': ('', 'learnt policy checkpoint (empty: the shipped one)'),
        'time_scale': ('sync', 'sync (the world waits for the graph; reproducible), max, or '
                               'simulated seconds per wall second (1.0: real time)'),
        'depth_rate': ('0.0', 'depth images per simulated second besides the decision images'),
        'stop_on_no_fit': ('false', 'end the feed at the first box that fits nowhere (the '
                                    "literature's protocol)"),
        'max_consecutive_no_fit': ('10', 'end the feed after this many no-fit boxes in a row '
                                         '(0: never)'),
        'n_containers': ('1', 'containers in the cell, each with its own camera (the layout '
                              'reaches 2 of the default size)'),
        'change_on_no_fit': ('false', 'a parcel that fits in no container: close the fullest, '
                                      'put an empty one in its place, try the parcel again'),
        'change_idle_arrivals': ('0', 'close a used container that took none of the last this '
                                      'many parcels (0: off)'),
        'change_fill_level': ('0.0', 'close a container at this share of its volume (0: off)'),
    }
    cfg = {name: LaunchConfiguration(name) for name in args}
    container = [1.2, 0.8, 0.8]
    # The cell owns the clock (/clock); every other node follows it (the arm node's timing,
    # the agent's depth freshness, the stamps).
    sim = {'use_sim_time': True}
    return LaunchDescription([
        *[DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in args.items()],
        Node(package='bpp_sim', executable='cell_node', name='cell_node', output='screen',
             parameters=[{'container_size': container, 'time_scale': cfg['time_scale'],
                          'depth_rate': cfg['depth_rate'],
                          'n_containers': cfg['n_containers']}]),
        Node(package='bpp_arm', executable='arm_node', name='arm_node', output='screen',
             parameters=[{**sim, 'n_containers': cfg['n_containers']}]),
        Node(package='bpp_agent', executable='agent_node', name='agent_node', output='screen',
             parameters=[{**sim, 'policy': cfg['policy'], 'checkpoint': cfg['checkpoint'],
                          'container_size': container, 'rule': 'com', 'orientations': 'yaw',
                          'generator': 'extreme', 'n_containers': cfg['n_containers'],
                          'change_on_no_fit': cfg['change_on_no_fit'],
                          'change_idle_arrivals': cfg['change_idle_arrivals'],
                          'change_fill_level': cfg['change_fill_level']}]),
        Node(package='bpp_sim', executable='conveyor_node', name='conveyor_node',
             output='screen',
             parameters=[{**sim, 'sequence_file': cfg['sequence_file'],
                          'dataset': cfg['dataset'], 'seed': cfg['seed'],
                          'stop_on_no_fit': cfg['stop_on_no_fit'],
                          'max_consecutive_no_fit': cfg['max_consecutive_no_fit']}]),
    ])
