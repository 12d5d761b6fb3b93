from setuptools import find_packages, setup

package_name = 'exo_drivers'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # The drives' EDS lives in the repository's config/ (one copy).
        ('share/' + package_name, ['../../config/cia402_drive.eds']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='EXO-UL8 stack maintainers',
    maintainer_email='exo-ul8-stack@users.noreply.github.com',
    description='ATI Net F/T (RDT/UDP) and CiA 402 (CANopen) drivers with device emulators.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ft_sensor_node = exo_drivers.ft_sensor_node:main',
            'joint_can_node = exo_drivers.joint_can_node:main',
        ],
        # CAN between processes over UDP on 127.0.0.1 (exo twin <-> the stack).
        'can.interface': [
            'exo_udp = exo_drivers.udpcan:UdpCanBus',
        ],
    },
)
