//! Reading a torch tensor in place, without numpy: what the hook of
//! `aegis_reflex.torch.tap` pushes once per forward call of the tapped layer.
//!
//! Two ways, the fast one first:
//! - DLPack's C exchange API (DLPack 1.2+, torch exposes it as
//!   `torch.Tensor.__dlpack_c_exchange_api__`): one C call fills a borrowed
//!   `DLTensor` with the device, dtype, shape, strides and data pointer. It is
//!   DLPack's own protocol for this ("faster exchange", no capsule, no Python
//!   call), and the types are `dlpack-ffi`'s.
//! - torch's Python accessors (`dtype`, `is_cpu`, `is_contiguous()`, `shape`,
//!   `data_ptr()`), for a torch that has no exchange table. Each costs
//!   0.1–0.4 µs through torch's argument parser.
//!
//! Either way a tensor this module does not take (another dtype, a GPU or
//! sparse tensor, a strided view, a subclass) is left to the general path of
//! `aegis_reflex._arrays`, which copies or refuses it with a message.

use std::ffi::{c_void, CStr};

use dlpack_ffi::{DLDataTypeCode, DLDeviceType, DLPackExchangeAPI, DLTensor};
use numpy::{IntoPyArray, PyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyCapsule, PyCapsuleMethods, PyTuple};

/// The capsule name DLPack's exchange protocol gives its table.
const EXCHANGE_API: &CStr = c"dlpack_exchange_api";

/// What a capture is compared with to be read in place as a torch tensor:
/// torch's `Tensor` type, `torch.float32`, and torch's DLPack exchange table
/// when it has one. They are taken from `sys.modules` (an episode never
/// imports torch itself: a capture can only be a tensor once the user has
/// imported it), the first time a capture is not a numpy array, and kept.
pub(crate) struct TorchKinds {
    tensor: Py<PyAny>,
    float32: Py<PyAny>,
    /// The capsule holding the exchange table, kept so that the table's
    /// pointer is known to stay valid (DLPack also requires the producer to
    /// keep it alive for the life of the process).
    exchange: Option<(Py<PyCapsule>, *const DLPackExchangeAPI)>,
}

// SAFETY: the raw table pointer is only dereferenced with the GIL held, and the
// table is immutable and lives as long as the process (DLPack's rule for it).
unsafe impl Send for TorchKinds {}
unsafe impl Sync for TorchKinds {}

/// A capture read in place: `positions × d` float32 values.
pub(crate) struct Capture<'a> {
    pub(crate) values: &'a [f32],
    pub(crate) positions: usize,
    pub(crate) d: usize,
}

impl TorchKinds {
    pub(crate) fn find(py: Python<'_>) -> PyResult<Option<TorchKinds>> {
        let modules = py.import("sys")?.getattr("modules")?;
        let Ok(torch) = modules.get_item("torch") else {
            return Ok(None);
        };
        let tensor = torch.getattr("Tensor")?;
        let exchange = exchange_table(&tensor);
        Ok(Some(TorchKinds {
            tensor: tensor.unbind(),
            float32: torch.getattr("float32")?.unbind(),
            exchange,
        }))
    }

    /// The same kinds without the exchange table: reads through the accessors.
    fn without_exchange(self) -> TorchKinds {
        TorchKinds {
            exchange: None,
            ..self
        }
    }

    /// Calls `f` with the capture `t` holds when `t` is exactly a torch.Tensor,
    /// float32, on the CPU, contiguous, and `[positions, d]` or
    /// `[1, positions, d]`; returns `None`, having called nothing, otherwise.
    pub(crate) fn with_capture<R>(
        &self,
        t: &Bound<'_, PyAny>,
        f: impl FnOnce(Capture<'_>) -> R,
    ) -> PyResult<Option<R>> {
        let py = t.py();
        // Exactly torch.Tensor (an identity test: `isinstance` would run torch's
        // Python-level `__instancecheck__`); a subclass takes the general path.
        // The exchange table is also only valid for the type it was found on.
        if !t.get_type().is(self.tensor.bind(py)) {
            return Ok(None);
        }
        if let Some((_, table)) = self.exchange {
            // SAFETY: the table came from torch.Tensor's capsule, is kept alive
            // by it, and its version and function were checked when found.
            let table = unsafe { &*table };
            return Ok(by_exchange(table, t).map(f));
        }
        Ok(self.by_accessors(t).map(|(address, positions, d)| {
            // SAFETY: `t` is a live torch.Tensor (the borrow keeps it alive for
            // this call) whose storage is contiguous, strided, on the CPU and
            // float32 with `positions * d` elements from `data_ptr()`, aligned
            // as checked. The GIL is held, so no Python code resizes or frees it
            // while the slice exists; as with numpy's read-only borrow, a torch
            // kernel running in another thread without the GIL could still
            // write to it, which the caller must not do to a capture they are
            // pushing. The slice does not outlive this call.
            let values =
                unsafe { std::slice::from_raw_parts(address as *const f32, positions * d) };
            f(Capture {
                values,
                positions,
                d,
            })
        }))
    }

    /// `(data address, positions, d)` from torch's Python accessors.
    fn by_accessors(&self, t: &Bound<'_, PyAny>) -> Option<(usize, usize, usize)> {
        let py = t.py();
        // No layout test: `is_contiguous()` raises for a sparse or MKL-DNN
        // tensor, and a nested tensor's shape is not a tuple of integers, so
        // either goes the general way.
        let plain = || -> PyResult<bool> {
            Ok(t.getattr(intern!(py, "dtype"))?.is(self.float32.bind(py))
                && t.getattr(intern!(py, "is_cpu"))?.is_truthy()?
                && t.call_method0(intern!(py, "is_contiguous"))?.is_truthy()?)
        };
        if !plain().unwrap_or(false) {
            return None;
        }
        // torch.Size is a tuple: read its items in place.
        let size = t.getattr(intern!(py, "shape")).ok()?;
        let size = size.cast::<PyTuple>().ok()?;
        if size.len() > 3 {
            return None;
        }
        let mut shape = [0usize; 3];
        for (slot, item) in shape.iter_mut().zip(size.iter()) {
            *slot = item.extract::<usize>().ok()?;
        }
        let (positions, d) = capture_shape(&shape[..size.len()])?;
        positions.checked_mul(d).filter(|n| *n > 0)?;
        let address = t
            .call_method0(intern!(py, "data_ptr"))
            .and_then(|a| a.extract::<usize>())
            .ok()?;
        (address != 0 && address % std::mem::align_of::<f32>() == 0)
            .then_some((address, positions, d))
    }
}

/// What `Episode.push_capture` reads in place from `t`, as a `[positions, d]`
/// copy, or `None` when it would leave `t` to the general path; `via` is
/// `"dlpack"` (the exchange table; an error when this torch has none) or
/// `"accessors"`. For the tests, which check that both ways read the same.
#[pyfunction]
pub(crate) fn _read_capture<'py>(
    t: &Bound<'py, PyAny>,
    via: &str,
) -> PyResult<Option<Bound<'py, PyArray2<f32>>>> {
    let py = t.py();
    let Some(kinds) = TorchKinds::find(py)? else {
        return Err(PyValueError::new_err("torch is not imported"));
    };
    let kinds = match via {
        "dlpack" if kinds.exchange.is_none() => {
            return Err(PyValueError::new_err(
                "this torch has no __dlpack_c_exchange_api__",
            ))
        }
        "dlpack" => kinds,
        "accessors" => kinds.without_exchange(),
        other => {
            return Err(PyValueError::new_err(format!(
                "via must be \"dlpack\" or \"accessors\", not {other:?}"
            )))
        }
    };
    kinds
        .with_capture(t, |c| {
            numpy::ndarray::Array2::from_shape_vec((c.positions, c.d), c.values.to_vec())
                .map(|a| a.into_pyarray(py))
        })?
        .transpose()
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// torch.Tensor's exchange table, when this torch has one of a DLPack major
/// version this module reads (1) with the borrowed-`DLTensor` export.
fn exchange_table(
    tensor_type: &Bound<'_, PyAny>,
) -> Option<(Py<PyCapsule>, *const DLPackExchangeAPI)> {
    let capsule = tensor_type
        .getattr(intern!(tensor_type.py(), "__dlpack_c_exchange_api__"))
        .ok()?;
    let capsule = capsule.cast_into::<PyCapsule>().ok()?;
    let table = capsule.pointer_checked(Some(EXCHANGE_API)).ok()?;
    let table = table.as_ptr() as *const DLPackExchangeAPI;
    // SAFETY: a capsule of this name holds a DLPackExchangeAPI whose header
    // (the version) is stable across DLPack versions; the rest is read only
    // once the major version is known to be the one of `dlpack-ffi`'s layout.
    let api = unsafe { &*table };
    (api.header.version.major == dlpack_ffi::DLPACK_MAJOR_VERSION
        && api.dltensor_from_py_object_no_sync.is_some())
    .then(|| (capsule.unbind(), table))
}

/// The capture `t` holds, read through DLPack's borrowed-`DLTensor` export.
fn by_exchange<'t>(table: &DLPackExchangeAPI, t: &'t Bound<'_, PyAny>) -> Option<Capture<'t>> {
    let export = table.dltensor_from_py_object_no_sync?;
    let mut dl = DLTensor {
        data: std::ptr::null_mut(),
        device: dlpack_ffi::DLDevice {
            device_type: DLDeviceType::kDLCPU,
            device_id: 0,
        },
        ndim: 0,
        dtype: dlpack_ffi::DLDataType {
            code: 0,
            bits: 0,
            lanes: 0,
        },
        shape: std::ptr::null_mut(),
        strides: std::ptr::null_mut(),
        byte_offset: 0,
    };
    // SAFETY: `t` is a live object of the type the table was found on; the
    // function fills `dl` with pointers torch owns, valid until control returns
    // to Python (this call holds the GIL throughout and `t` borrowed).
    if unsafe { export(t.as_ptr() as *mut c_void, &mut dl) } != 0 {
        // Torch could not describe it (a tensor that needs grad, a neg/conj
        // view, ...): the general path will say why, or copy it.
        PyErr::take(t.py());
        return None;
    }
    if dl.device.device_type != DLDeviceType::kDLCPU
        || dl.dtype.code != DLDataTypeCode::kDLFloat.0 as u8
        || dl.dtype.bits != 32
        || dl.dtype.lanes != 1
        || !(2..=3).contains(&dl.ndim)
        || dl.shape.is_null()
        || dl.strides.is_null()
    {
        return None;
    }
    let ndim = dl.ndim as usize;
    // SAFETY: DLPack requires `shape` and `strides` (not null, checked) to hold
    // `ndim` entries each.
    let (shape, strides) = unsafe {
        (
            std::slice::from_raw_parts(dl.shape, ndim),
            std::slice::from_raw_parts(dl.strides, ndim),
        )
    };
    let mut dims = [0usize; 3];
    for (slot, &n) in dims.iter_mut().zip(shape) {
        *slot = usize::try_from(n).ok()?;
    }
    let (positions, d) = capture_shape(&dims[..ndim])?;
    let n = positions.checked_mul(d).filter(|n| *n > 0)?;
    if !row_major(&dims[..ndim], strides) {
        return None;
    }
    let address = (dl.data as usize).checked_add(usize::try_from(dl.byte_offset).ok()?)?;
    if dl.data.is_null() || address % std::mem::align_of::<f32>() != 0 {
        return None;
    }
    // SAFETY: torch described `n` contiguous float32 elements on the CPU from
    // `address` (row-major strides checked above, aligned), owned by `t`, which
    // the borrow keeps alive; the GIL is held, so no Python code frees or
    // resizes the storage while the slice lives (it does not outlive the
    // caller's closure). As with numpy's read-only borrow, a torch kernel
    // running without the GIL in another thread could still write to it.
    let values = unsafe { std::slice::from_raw_parts(address as *const f32, n) };
    Some(Capture {
        values,
        positions,
        d,
    })
}

/// Whether `strides` (in elements) lay `shape` out row-major without gaps. A
/// dimension of size 1 may carry any stride (torch leaves them so).
fn row_major(shape: &[usize], strides: &[i64]) -> bool {
    let mut expected: i64 = 1;
    for (&n, &stride) in shape.iter().zip(strides).rev() {
        if n != 1 && stride != expected {
            return false;
        }
        let Some(next) = i64::try_from(n).ok().and_then(|n| expected.checked_mul(n)) else {
            return false;
        };
        expected = next;
    }
    true
}

/// `[positions, d]` from a capture's shape, dropping a leading batch of 1.
pub(crate) fn capture_shape(shape: &[usize]) -> Option<(usize, usize)> {
    match *shape {
        [p, d] | [1, p, d] => Some((p, d)),
        _ => None,
    }
}
