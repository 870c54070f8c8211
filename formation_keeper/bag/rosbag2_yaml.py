"""
Serialise plain data to YAML laid out as rosbag2 writes it (yaml-cpp's block style).

Both the offered QoS profiles of a channel (`formation_keeper.bag.qos`) and ``metadata.yaml``
(`formation_keeper.bag.metadata`) are written this way, so that a bag reads like one recorded
by ``ros2 bag record`` (yaml-cpp emitter, as used by
``rosbag2_storage/src/rosbag2_storage/metadata_io.cpp`` in https://github.com/ros2/rosbag2).
"""

from __future__ import annotations

from typing import Any

import yaml


class _Rosbag2Dumper(yaml.SafeDumper):
    """YAML dumper laid out like yaml-cpp: block style, sequences indented under their key."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


def _represent_none(dumper: yaml.SafeDumper, _value: None) -> yaml.Node:
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


_Rosbag2Dumper.add_representer(type(None), _represent_none)


def dump_yaml(data: Any) -> str:
    """Serialise plain data to block-style YAML the way rosbag2 lays it out."""
    return yaml.dump(data, Dumper=_Rosbag2Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=2**16)


__all__ = ['dump_yaml']
