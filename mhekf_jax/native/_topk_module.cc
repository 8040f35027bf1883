// The Python extension module mhekf_jax.native._topk: hands the two XLA FFI handlers of
// topk.cc to Python as PyCapsules, for jax.ffi.register_ffi_target (mhekf_jax/native/__init__.py).
//
// Built by pip at install time (setup.py) together with topk.cc; nothing is compiled at import.
// A capsule with a NULL name is what jax.ffi.pycapsule makes and what XLA accepts.

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "xla/ffi/api/c_api.h"

// Defined in topk.cc by XLA_FFI_DEFINE_HANDLER_SYMBOL (the same declaration as
// XLA_FFI_DECLARE_HANDLER_SYMBOL, without pulling the C++ FFI API into this file).
extern "C" XLA_FFI_Error* MhekfTopKF32(XLA_FFI_CallFrame* call_frame);
extern "C" XLA_FFI_Error* MhekfTopKF64(XLA_FFI_CallFrame* call_frame);

namespace {

PyObject* Capsule(XLA_FFI_Handler* handler) {
  return PyCapsule_New(reinterpret_cast<void*>(handler), nullptr, nullptr);
}

PyObject* TopKF32(PyObject*, PyObject*) { return Capsule(MhekfTopKF32); }
PyObject* TopKF64(PyObject*, PyObject*) { return Capsule(MhekfTopKF64); }

PyMethodDef kMethods[] = {
    {"topk_f32", TopKF32, METH_NOARGS,
     "topk_f32()\n--\n\nPyCapsule of the float32 top-k XLA FFI handler (MhekfTopKF32)."},
    {"topk_f64", TopKF64, METH_NOARGS,
     "topk_f64()\n--\n\nPyCapsule of the float64 top-k XLA FFI handler (MhekfTopKF64)."},
    {nullptr, nullptr, 0, nullptr},
};

PyModuleDef kModule = {
    PyModuleDef_HEAD_INIT,
    "mhekf_jax.native._topk",
    "The native top-k kernel's XLA FFI handlers (lax.top_k's indices, bit-identical).",
    -1,
    kMethods,
    nullptr,
    nullptr,
    nullptr,
    nullptr,
};

}  // namespace

PyMODINIT_FUNC PyInit__topk(void) {
  PyObject* module = PyModule_Create(&kModule);
  if (module == nullptr) return nullptr;
  // 1 where setup.py had to build without select.h's per-CPU clones (-DMHEKF_NO_CLONES).
#ifdef MHEKF_NO_CLONES
  const long no_clones = 1;
#else
  const long no_clones = 0;
#endif
  if (PyModule_AddIntConstant(module, "NO_CLONES", no_clones) < 0) {
    Py_DECREF(module);
    return nullptr;
  }
  // The jaxlib whose XLA FFI headers this was compiled against (setup.py defines it); the
  // loader uses the kernel only with that same jaxlib.
#ifndef MHEKF_JAXLIB_VERSION
#define MHEKF_JAXLIB_VERSION ""
#endif
  if (PyModule_AddStringConstant(module, "JAXLIB_VERSION", MHEKF_JAXLIB_VERSION) < 0) {
    Py_DECREF(module);
    return nullptr;
  }
  return module;
}
