"""A node's configuration from standard ROS arguments: defaults, files, ``-p``, checked strictly.

Order of precedence (later wins): the node's installed defaults (``config/model.yaml`` and its
own ``config/<node>.yaml``), the values derived from ``scenario_file`` (nodes that take one),
then what rcl parsed from ``--ros-args`` (``--params-file`` and ``-p``). rclpy would ignore an
undeclared override; :func:`resolve` refuses one addressed to this node (see
:mod:`ballbot_msgs_py.params` for which sections count as addressed), a wrong type and an out of
range value, with one line naming the key. :func:`declare` then declares every parameter, with
its :class:`rcl_interfaces.msg.ParameterDescriptor`, at the validated value, so ``ros2 param``
(``list_parameters``, ``get_parameters``, ``describe_parameters``) shows what the node uses.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.param_specs import ParamSpec, build_config, parameter_specs
from ballbot_msgs_py.params import file_sections, ros_args_files_and_overrides

#: rcl appends the C source location of a parse error; a user needs only the sentence.
_RCL_LOCATION = re.compile(r",? at /\S+:\d+")
INT64_MAX = 2 ** 63 - 1


def check_files_exist(ros_args: Sequence[str]) -> None:
    """Refuse a missing or malformed ``--params-file`` before rcl does (rcl would print two lines
    and a C source location)."""
    files, _ = ros_args_files_and_overrides(list(ros_args))
    for path in files:
        file_sections(path, "/")


def init_rclpy(program: str, ros_args: Sequence[str], own_signal_handlers: bool = False) -> None:
    """``rclpy.init`` with ``ros_args``; a parse error becomes one ConfigError line.

    With ``own_signal_handlers`` rclpy installs none: the caller stops on SIGINT/SIGTERM itself
    (:func:`ballbot_msgs_py.node_runtime.run_node` finishes the callback in progress first).

    rcl logs its own "Failed to parse global arguments" to stderr before raising: that output is
    captured while initializing, so a bad argument prints exactly one line.
    """
    import rclpy

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), 2)
        try:
            if own_signal_handlers:
                from rclpy.signals import SignalHandlerOptions
                rclpy.init(args=[program, *ros_args],
                           signal_handler_options=SignalHandlerOptions.NO)
            else:
                rclpy.init(args=[program, *ros_args])
        except Exception as exc:  # RCLError, UnknownROSArgsError: both are the user's arguments
            os.dup2(saved, 2)
            text = _RCL_LOCATION.sub("", str(exc)).replace("failed to initialize rcl: ", "")
            raise ConfigError(f"--ros-args: {text.strip()}") from None
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def probe(node_name: str) -> tuple[str, dict[str, Any], set[str]]:
    """What rcl resolved for a node of this name: (fully qualified name, overrides, the names
    rclpy declares itself, e.g. ``use_sim_time``).

    A short-lived node without services or rosout: the real node is built from the validated
    config, so the overrides must be known first (rcl applies remaps of the name and namespace).
    """
    import rclpy
    from rclpy.parameter import Parameter

    node = rclpy.create_node(node_name, start_parameter_services=False, enable_rosout=False)
    try:
        fqn = node.get_fully_qualified_name()
        overrides = {}
        for name, param in node._parameter_overrides.items():   # what rcl parsed, no public API
            overrides[name] = None if param.type_ == Parameter.Type.NOT_SET else param.value
        own = set(node._parameters)
    finally:
        node.destroy_node()
    return fqn, overrides, own


def resolve(config_cls: type, fqn: str, default_files: Iterable[str | Path],
            ros_args: Sequence[str], overrides: Mapping[str, Any], reserved: set[str],
            scenario_values: Callable[[str], Mapping[str, Any]] | None = None
            ) -> tuple[Any, dict[str, Any]]:
    """The validated config and the value of every parameter (see the module docstring).

    Parameters
    ----------
    config_cls : dataclass type
        The node's frozen config.
    fqn : str
        The node's fully qualified name (``/robot1/sim_node``).
    default_files : iterable of paths
        The installed defaults, in order.
    ros_args : sequence of str
        The arguments given to rclpy (for the files and names the user addressed).
    overrides : mapping
        The values rcl parsed (:func:`probe`).
    reserved : set of str
        Parameters rclpy declares itself; never refused.
    scenario_values : callable, optional
        ``path -> {parameter: value}`` for a config with a ``scenario_file`` parameter.
    """
    specs = {s.name: s for s in parameter_specs(config_cls)}
    groups = {name.split(".", 1)[0] for name in specs if "." in name}

    def keep(values: Mapping[str, Any], strict: bool, origin: str) -> dict[str, Any]:
        out = {}
        for key, value in values.items():
            if key in specs:
                out[key] = _from_ros(specs[key], value)
            elif key in reserved:
                continue
            elif strict or key.split(".", 1)[0] in groups:
                raise ConfigError(f"{key}: unknown parameter of {fqn.lstrip('/')} ({origin})")
        return out

    defaults: dict[str, Any] = {}
    for path in default_files:
        named, wildcard = file_sections(path, fqn)
        defaults.update(keep(wildcard, False, str(path)))
        defaults.update(keep(named, True, str(path)))
    user_files, user_names = ros_args_files_and_overrides(list(ros_args))
    addressed = set(user_names)
    for path in user_files:
        named, _ = file_sections(path, fqn)
        addressed |= set(named)
    user = {}
    for key, value in overrides.items():
        user.update(keep({key: value}, key in addressed, "--ros-args"))
    merged = {**defaults, **user}
    scenario = merged.get("scenario_file")
    if scenario and scenario_values is not None:
        from_scenario = keep(scenario_values(scenario), True, f"scenario {scenario}")
        merged = {**defaults, **from_scenario, **user}
    return build_config(config_cls, merged)


def _from_ros(spec: ParamSpec, value: Any) -> Any:
    """rcl gives an empty list as 'not set'; anything else is checked by the dataclass."""
    if value is None and spec.is_array:
        return []
    if value is None:
        raise ConfigError(f"{spec.name}: no value given")
    return value


def descriptor(spec: ParamSpec):
    """The ParameterDescriptor of one parameter: type, description with unit, range, read-only."""
    from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                    ParameterType)

    kinds = {"double": ParameterType.PARAMETER_DOUBLE, "integer": ParameterType.PARAMETER_INTEGER,
             "bool": ParameterType.PARAMETER_BOOL, "string": ParameterType.PARAMETER_STRING,
             "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
             "integer_array": ParameterType.PARAMETER_INTEGER_ARRAY,
             "bool_array": ParameterType.PARAMETER_BOOL_ARRAY,
             "string_array": ParameterType.PARAMETER_STRING_ARRAY}
    doc = spec.doc
    out = ParameterDescriptor(name=spec.name, type=kinds[spec.kind],
                              description=spec.description(),
                              read_only=True if doc is None else doc.read_only)
    bounds = doc.bounds() if doc is not None else None
    if bounds is not None and spec.kind == "double":
        low, high = (max(min(b, sys.float_info.max), -sys.float_info.max) for b in bounds[:2])
        out.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    elif bounds is not None and spec.kind == "integer":
        low, high = (int(max(min(b, INT64_MAX), -INT64_MAX)) for b in bounds[:2])
        out.integer_range = [IntegerRange(from_value=low, to_value=high, step=0)]
    return out


def declare(node, config_cls: type, values: Mapping[str, Any]) -> None:
    """Declare every parameter of ``config_cls`` on ``node`` at its validated value.

    Parameters rclpy declared itself (``use_sim_time``) keep rclpy's declaration.
    """
    from rclpy.parameter import Parameter

    for spec in parameter_specs(config_cls):
        if node.has_parameter(spec.name):
            continue
        value = values[spec.name]
        if isinstance(value, list) and not value:
            # rclpy infers BYTE_ARRAY from an empty list: give the type explicitly
            param = Parameter(spec.name, Parameter.Type[spec.kind.upper()], [])
            node._declare_parameter_common([param], {spec.name: descriptor(spec)})
        else:
            node.declare_parameter(spec.name, value, descriptor(spec), ignore_override=True)
