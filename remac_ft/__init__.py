"""remac-ft: REMAC finetuning and asynchronous evaluation for action-chunking policies."""

__version__ = "0.1.0"
