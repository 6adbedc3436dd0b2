"""ament_python package ``tgsformer_ros`` (also ``pip install -e .``)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "tgsformer_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="TGSFormer: online semantic occupancy mapping from a moving camera, with a ROS 2 node",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=["tgsformer_core", "tgsformer_core.*", "tgsformer_ros", "tgsformer_ros.*", "msg_conversions", "msg_conversions.*", "bags", "bags.*"]),
    package_data={"tgsformer_core": ["models/presets/*.yaml", "checkpoints/*/*.safetensors", "checkpoints/*/*.yaml", "checkpoints/*/*.json", "geometry/native/*.c"]},
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
    install_requires=["torch", "numpy", "safetensors", "pyyaml", "pillow", "tqdm"],
    zip_safe=False,
    entry_points={
        "console_scripts": [
            "mapper = tgsformer_ros.mapper:main",
            "tgsformer = tgsformer_ros.cli:main",
        ]
    },
)
