/* The STAF fit's compiled kernels as one library: Eq. 6 (_eq6.c) and the image-wide
 * operations on its maps (_grid.c). Plain C functions called through ctypes, which
 * releases the GIL (pipeline/core/kernels.py); ahead-of-time compiled with the package,
 * so a fit pays no JIT start-up or cache load. The library is also a (method-less)
 * Python extension module, so that setuptools builds, installs and packages it like
 * any other. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels",
                                    "The STAF fit's compiled kernels (called through ctypes).",
                                    -1, NULL};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
