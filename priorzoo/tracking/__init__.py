"""What a run shows besides its CSVs: TensorBoard / W&B curves (`loggers`) and evaluation videos (`video`)."""
