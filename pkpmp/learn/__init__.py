"""Learned body schemas: transform layer (pytorch-kinematics), ANN, PINN, leg-wise; data, training, checkpoints."""

from pkpmp.learn.checkpoint import load_schema, read_metadata, save_schema
from pkpmp.learn.data import Dataset, load_measured, save_measured, self_supervised_dataset
from pkpmp.learn.models import MODELS, ANNSchema, LearnedSchema, LegwiseSchema, PINNSchema, build_model
from pkpmp.learn.train import RECIPES, Evaluation, Recipe, TrainResult, evaluate_schema, train_schema, write_curve
from pkpmp.learn.transform import TransformLayer

__all__ = [
    "ANNSchema",
    "Dataset",
    "Evaluation",
    "LearnedSchema",
    "LegwiseSchema",
    "MODELS",
    "PINNSchema",
    "RECIPES",
    "Recipe",
    "TrainResult",
    "TransformLayer",
    "build_model",
    "evaluate_schema",
    "load_measured",
    "load_schema",
    "read_metadata",
    "save_measured",
    "save_schema",
    "self_supervised_dataset",
    "train_schema",
    "write_curve",
]
