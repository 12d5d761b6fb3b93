from setuptools import find_packages, setup

package_name = 'exo_admittance'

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
    description='Joint-space first-order admittance model and low-level PD law for an EXO-UL8-class exoskeleton.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'admittance_node = exo_admittance.nodes:admittance_main',
            'pd_bridge_node = exo_admittance.nodes:pd_bridge_main',
        ],
    },
)
