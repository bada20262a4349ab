"""The flight software in C (``fsw/``): its start-up tables, its build and its Python binding."""
