"""LTI model structures, the chirp of eq. (1), output-error NLS identification and validation;
node identification."""
