# bpp cell in the official ROS 2 Jazzy image (Ubuntu 24.04, Python 3.12).
#   docker build -f docker/Dockerfile -t bpp-cell .
#   docker run --rm bpp-cell                      # colcon test + colcon test-result --verbose
#   docker run --rm -it bpp-cell bash             # a shell with the workspace sourced
# ROS packages come from apt through rosdep (package.xml files); the rest from pip at the same
# versions requirements.txt pins, where wheels exist for Python 3.12.
FROM ros:jazzy-ros-base

ARG DEBIAN_FRONTEND=noninteractive
# Ubuntu 24.04 marks the system Python externally managed; this image is ours alone.
ENV PIP_BREAK_SYSTEM_PACKAGES=1 \
    PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    RMW_IMPLEMENTATION=rmw_fastrtps_cpp

RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential python3-pip python3-colcon-common-extensions \
        python3-rosdep ros-jazzy-rmw-fastrtps-cpp ros-jazzy-ament-flake8 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
COPY requirements.txt /ws/requirements.txt
# Python packages that rosdep does not cover, pinned as in requirements.txt. torch comes from
# the CPU wheel index so the image does not pull a multi-GB CUDA build.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
RUN pin() { grep -i "^$1==" /ws/requirements.txt; } \
 && pip3 install --index-url "$TORCH_INDEX" "$(pin torch)" \
 && pip3 install "$(pin pybullet)" "$(pin ruckig)" "$(pin gymnasium)" "$(pin rosbags)" \
        "$(pin tqdm)" "$(pin hypothesis)" "$(pin example-robot-data)" \
        "$(pin opencv-python-headless)" "$(pin matplotlib)"

COPY ros2_ws/src /ws/src
RUN . /opt/ros/jazzy/setup.sh \
 && apt-get update \
 && (rosdep update --rosdistro jazzy || true) \
 && rosdep install --from-paths src --ignore-src -y --rosdistro jazzy \
        --skip-keys "python3-opencv" \
 && rm -rf /var/lib/apt/lists/* \
 && colcon build --event-handlers console_cohesion+

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash", "-c", "colcon test --event-handlers console_direct+ && colcon test-result --verbose"]
