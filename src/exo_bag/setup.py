from setuptools import find_packages, setup

package_name = 'exo_bag'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='EXO-UL8 stack maintainers',
    maintainer_email='exo-ul8-stack@users.noreply.github.com',
    description='rosbag2-compatible MCAP bags: writer, reader (on mcap\'s StreamReader) and recovery of killed recordings.',
    license='Apache-2.0',
)
