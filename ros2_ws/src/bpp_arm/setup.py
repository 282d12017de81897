from setuptools import find_packages, setup

package_name = 'bpp_arm'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='bpp cell maintainers',
    maintainer_email='maintainers@bpp-cell.dev',
    description=(
        'UR10 kinematics, ruckig-timed pick-and-place trajectories, and the arm node that '
        'speaks the Universal Robots ROS 2 driver interfaces.'
    ),
    license='Apache-2.0',
    # colcon runs pytest only when it finds a 'test' extra (tests_require is ignored).
    extras_require={'test': ['pytest', 'hypothesis']},
    entry_points={
        'console_scripts': [
            'arm_node = bpp_arm.arm_node:main',
        ],
    },
)
