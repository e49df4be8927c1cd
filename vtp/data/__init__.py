"""The dataset: shard writer and its workers, integrity, merge, the reader and the LightningDataModule.

``ShardDataModule`` is imported lazily: the simulation workers import ``vtp.data.config`` and must not
pay for torch and Lightning.
"""


def __getattr__(name: str):
    if name == "ShardDataModule":
        from vtp.data.datamodule import ShardDataModule

        return ShardDataModule
    if name == "DatasetWriter":
        from vtp.data.dataset_writer import DatasetWriter

        return DatasetWriter
    raise AttributeError(name)


__all__ = ["DatasetWriter", "ShardDataModule"]
