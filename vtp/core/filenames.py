"""The names of the files vtp writes and reads back: defined once, for the writer and every reader."""

DATASET_MANIFEST = "dataset.json"  # beside a dataset's shards: schema, counts, hashes, statistics (`vtp data`)
BASELINES = "baselines.json"  # the baselines fitted on a dataset (`vtp baselines`), beside its shards or in --out
BASELINES_TABLE = "baselines.md"  # the same as markdown tables
RUN_CONFIG = "config.yaml"  # a fit's full LightningCLI config, in its runs/NAME/version_N folder
TEST_METRICS = "test_metrics.json"  # a run's test figures, beside its config.yaml (`--test_after_fit`, `vtp test`)
