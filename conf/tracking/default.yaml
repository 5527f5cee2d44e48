# The defaults: pipeline.config TrackingConfig (MLflow; uri null: $MLFLOW_TRACKING_URI if set, else sqlite:///<paths.root>/mlflow.db).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
