"""Training loggers: ``csv`` (append-only files and the learning-curve PNG), ``tensorboard``
(extra ``sare[tensorboard]``) and ``wandb`` (extra ``sare[wandb]``)."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("logger", "csv", "sare_loggers.csv_logger:CsvLogger", "append-only metrics.csv / val_metrics.csv and learning_curve.png")
    register("logger", "tensorboard", "sare_loggers.tensorboard:TensorBoardLogger", "TensorBoard event files (pip install 'sare[tensorboard]')")
    register("logger", "wandb", "sare_loggers.wandb_logger:WandbLogger", "Weights & Biases run, online or offline (pip install 'sare[wandb]')")
