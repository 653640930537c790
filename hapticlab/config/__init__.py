"""Configuration files (rig files, later protocol files): YAML with line-accurate errors."""

from hapticlab.config.yaml_source import (
    ConfigError,
    FieldPath,
    YamlSource,
    format_path,
    load_yaml,
    parse_yaml,
    validate,
)

__all__ = [
    "ConfigError",
    "FieldPath",
    "YamlSource",
    "format_path",
    "load_yaml",
    "parse_yaml",
    "validate",
]
