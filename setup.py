"""pip-installable ROS-free core of fjr: the model, simulator and control law.

    pip install .          # fjr_plant + fjr_control without their ROS node modules

The ROS 2 package (nodes, messages) is built with colcon from package.xml and
CMakeLists.txt; this file is for people who only want the model, the simulator,
the law and the offline tools (fjr-sim, fjr-figures).
"""

from setuptools import setup

ROS_MODULES = ["fjr_plant.plant_node", "fjr_control.controller_node", "fjr_common.ros_params", "fjr_control.recorder_node", "fjr_control.demo"]

setup(
    name="fjr",
    version="0.1.0",
    description="Smooth sliding-mode motion/force control of a constrained flexible-joint robot",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=["fjr_common", "fjr_plant", "fjr_control"],
    exclude_package_data={"": ["plant_node.py", "controller_node.py", "ros_params.py", "recorder_node.py", "demo.py"]},
    py_modules=[],
    install_requires=["numpy>=2.0", "scipy>=1.13", "casadi>=3.6", "pyyaml>=6.0"],
    extras_require={"viz": ["rerun-sdk>=0.41", "matplotlib>=3.8"]},
    entry_points={"console_scripts": [
        "fjr-sim = fjr_control.sim:main",
        "fjr-figures = fjr_control.figures:main",
    ]},
)
