"""A worked rigsync plugin (docs/plugins.md): a rig family and a sink."""
