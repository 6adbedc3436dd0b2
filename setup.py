"""ament_python package ``tgsformer_ros`` (also ``pip install -e .``)."""

from glob import glob

from setuptools import find_namespace_packages, setup

PACKAGE = "tgsformer_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="TGSFormer: online semantic occupancy mapping from a moving camera, with a ROS 2 node",
    license="Apache-2.0",
    python_requires=">=3.10",
    # Namespace packages too: the data folders (checkpoints/tiny, models/presets, geometry/native's
    # sources) are then declared, so a wheel or a colcon install carries them without setuptools'
    # "absent from the packages configuration" fallback (tests/test_packaging.py builds one).
    packages=find_namespace_packages(
        include=["tgsformer_core", "tgsformer_core.*", "tgsformer_ros", "tgsformer_ros.*", "msg_conversions", "msg_conversions.*", "bags", "bags.*"],
        exclude=["*.__pycache__", "bags.golden", "bags.golden.*"],
    ),
    package_data={
        "tgsformer_core": ["models/presets/*.yaml", "checkpoints/*/*.safetensors", "checkpoints/*/*.yaml", "checkpoints/*/*.json", "geometry/native/*.c"]
    },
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
