"""Robot descriptions as data (YAML). Read them with :func:`rbfm_sdk.config.load_robot_config`."""
