"""Demonstration data: synthetic valve-reaching demonstrations and the LASA handwriting data set."""
