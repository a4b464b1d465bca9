"""
Node parameters from the schema: :class:`ParamSpec` and the spec lists of each node.

A :class:`ParamSpec` is a :class:`~flexarm_ros.schema.Setting` that also
builds its ``rcl_interfaces/ParameterDescriptor`` (type, description with the
unit, range, constraints, read-only). :func:`node_specs` gives the specs a
node declares, generated from :data:`flexarm_ros.schema.SETTINGS`, with the
defaults of the shared file ``config/flexarm.yaml`` (so that it loads into any
node with ``--params-file``).
"""

import dataclasses

from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType)
from rclpy.parameter import Parameter

from flexarm_ros.core.params import MODEL_KEYS, model_params
from flexarm_ros.schema import node_settings, Setting

__all__ = ['ParamSpec', 'check_model', 'model_values', 'node_specs']

_KINDS = {
    'bool': ParameterType.PARAMETER_BOOL,
    'integer': ParameterType.PARAMETER_INTEGER,
    'double': ParameterType.PARAMETER_DOUBLE,
    'string': ParameterType.PARAMETER_STRING,
    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
    'string_array': ParameterType.PARAMETER_STRING_ARRAY,
}


@dataclasses.dataclass(frozen=True)
class ParamSpec(Setting):
    """
    One node parameter: a :class:`~flexarm_ros.schema.Setting` with its ROS descriptor.

    Built from the schema with :meth:`from_setting`; the constructor takes the
    fields of :class:`~flexarm_ros.schema.Setting` (``name``, ``default``,
    ``description``, then ``lo``, ``hi``, ``strict``, ``length``,
    ``min_length``, ``pairs``, ``choices``, ``read_only``... by keyword).
    """

    @classmethod
    def from_setting(cls, item):
        """Return the spec of the schema's setting ``item``."""
        return cls(**{f.name: getattr(item, f.name) for f in dataclasses.fields(Setting)})

    @property
    def value(self):
        """The default as rclpy declares it (an array as a list; an empty string array unset)."""
        if self.kind == 'string_array' and not self.default:
            return Parameter.Type.STRING_ARRAY  # rclpy cannot type an empty list
        return list(self.default) if self.kind.endswith('_array') else self.default

    def descriptor(self):
        """Return the ``rcl_interfaces/ParameterDescriptor`` of the parameter."""
        desc = ParameterDescriptor(
            name=self.name, type=_KINDS[self.kind], description=self.full_description,
            additional_constraints=self.constraints, read_only=self.read_only)
        if self.lo is not None and self.hi is not None:
            if self.kind == 'double':
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(self.lo), to_value=float(self.hi), step=0.0)]
            elif self.kind == 'integer':
                desc.integer_range = [IntegerRange(
                    from_value=int(self.lo), to_value=int(self.hi), step=0)]
        return desc


def node_specs(node, profile='ideal', config=None, classes=None):
    """
    Return the parameters a node declares, generated from the schema.

    Parameters
    ----------
    node : str
        A node of :func:`flexarm_ros.schema.node_settings` (``'plant'``,
        ``'observer'``, ``'controller'``, ``'monitor'``, ``'markers'``, ``'injector'``,
        ``'recorder'``).
    profile : str
        Sensor profile whose values are the defaults of ``sensors.*``.
    config : dict, optional
        Shared parameter file (default the package's ``flexarm.yaml``).
    classes : dict, optional
        ``{name: ParamSpec subclass}`` for parameters checked in their own way.

    Returns
    -------
    list of ParamSpec
        In the order of :data:`flexarm_ros.schema.SETTINGS`.

    """
    classes = classes or {}
    return [classes.get(item.name, ParamSpec).from_setting(item)
            for item in node_settings(node, config, profile)]


def model_values(values):
    """Return the ``model`` section (key -> float) of a node's parameter values."""
    return {key: values[f'model.{key}'] for key in MODEL_KEYS}


def check_model(values):
    """Validate the ``model.*`` values; return :class:`FlexarmParams` or raise ``ValueError``."""
    return model_params(model_values(values))
