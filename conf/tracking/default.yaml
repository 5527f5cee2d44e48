# MLflow. uri null: $MLFLOW_TRACKING_URI if set, else sqlite:///<paths.root>/mlflow.db
enabled: true
uri: null
experiment: lfcc
run_name: null
metric_batch: 200
