# ROS 2 Jazzy image with the workspace built by colcon.
#   docker build -f docker/Dockerfile -t exo-ul8 .
#   docker run --rm -it --network host --cap-add NET_ADMIN exo-ul8
# (see docs/docker.md for the host's CAN interface)
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive

COPY src/ /exo/src/
COPY config/ /exo/config/
COPY ros2_ws/ /exo/ros2_ws/
WORKDIR /exo/ros2_ws

# Dependencies from the packages' package.xml (numpy, scipy, yaml, pinocchio).
RUN apt-get update \
 && rosdep update --rosdistro jazzy \
 && rosdep install --from-paths src --ignore-src --rosdistro jazzy -y \
 && apt-get install -y --no-install-recommends can-utils iproute2 \
 && rm -rf /var/lib/apt/lists/*

# What rosdep has no key for (bags, python-can-remote), pinned as in requirements.txt.
RUN apt-get update && apt-get install -y --no-install-recommends python3-pip \
 && rm -rf /var/lib/apt/lists/* \
 && pip3 install --no-cache-dir --break-system-packages \
      mcap==1.6.0 mcap-ros2-support==0.6.0 rosbags==0.11.9 python-can-remote==0.3.0

RUN source /opt/ros/jazzy/setup.bash && colcon build --event-handlers console_cohesion-

RUN echo 'source /opt/ros/jazzy/setup.bash && source /exo/ros2_ws/install/setup.bash' >> /root/.bashrc
CMD ["bash"]
