"""Configuration: the strict YAML loader and the schemas built on it."""
from modarm.config.loader import (Check, ValidationContext, check, error_at, in_range,
                                  load_csv_rows, load_file, load_text, non_negative, one_of,
                                  positive, where)

__all__ = ["Check", "ValidationContext", "check", "error_at", "in_range", "load_csv_rows",
           "load_file", "load_text", "non_negative", "one_of", "positive", "where"]
