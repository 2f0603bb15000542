//! Choosing where the network runs.

use crate::error::ModelError;

/// Parses a device as given on a command line or in a config: `cpu`, `cuda` (the first
/// GPU) or `cuda:N`. The one parser of devices: the nodes (`device` parameter),
/// `v2xpnp train` / `eval` (`--device`) and the benches (`--device=`) all call it.
///
/// CUDA devices are checked against what libtorch sees, so a CPU-only build or a
/// machine without a GPU fails here, with the reason
/// ([`cuda_unavailable_reason`]), rather than at the first tensor or, worse, by
/// running on the CPU.
///
/// ```
/// use v2xpnp_models::device::parse_device;
///
/// assert_eq!(parse_device("cpu")?, tch::Device::Cpu);
/// assert!(parse_device("gpu").is_err());
/// # Ok::<(), v2xpnp_models::error::ModelError>(())
/// ```
pub fn parse_device(s: &str) -> Result<tch::Device, ModelError> {
    let index = match s {
        "cpu" => return Ok(tch::Device::Cpu),
        "cuda" => 0,
        _ => match s.strip_prefix("cuda:") {
            // Digits only: `str::parse` would also take `+1`.
            Some(n) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => n
                .parse()
                .map_err(|_| ModelError::InvalidDevice { spec: s.to_owned() })?,
            _ => return Err(ModelError::InvalidDevice { spec: s.to_owned() }),
        },
    };
    if !tch::Cuda::is_available() {
        return Err(ModelError::CudaUnavailable {
            spec: s.to_owned(),
            reason: cuda_unavailable_reason(),
        });
    }
    let count = usize::try_from(tch::Cuda::device_count()).unwrap_or(0);
    if index >= count {
        return Err(ModelError::NoSuchCudaDevice {
            spec: s.to_owned(),
            count,
        });
    }
    Ok(tch::Device::Cuda(index))
}

/// The path of a shared library this process has loaded whose file name starts with
/// `prefix` (`libtorch_cuda.so`), from `/proc/self/maps`.
fn loaded_library(prefix: &str) -> Option<String> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .find(|path| {
            path.rsplit('/')
                .next()
                .is_some_and(|name| name.starts_with(prefix))
        })
        .map(str::to_owned)
}

/// Whether this process links libtorch's CUDA backend (`libtorch_cuda.so` is loaded):
/// a build made with `scripts/cargo_cuda.sh` against `.deps/libtorch-cuda`, or against
/// any libtorch with CUDA. The default build (`.deps/libtorch`) is CPU-only.
pub fn links_libtorch_cuda() -> bool {
    loaded_library("libtorch_cuda.so").is_some()
}

/// Why libtorch sees no CUDA device, for [`ModelError::CudaUnavailable`]: a CPU-only
/// build (and how to make one with CUDA), or a CUDA build without an NVIDIA driver, or
/// with a driver that reports no usable GPU (`CUDA_VISIBLE_DEVICES` named when set).
pub fn cuda_unavailable_reason() -> String {
    let Some(torch_cuda) = loaded_library("libtorch_cuda.so") else {
        return "this build links libtorch for the CPU only (no libtorch_cuda.so loaded); \
                a CUDA build comes from `scripts/setup.sh --cuda` and \
                `scripts/cargo_cuda.sh build --release ...` in the source tree"
            .to_owned();
    };
    let hidden = std::env::var("CUDA_VISIBLE_DEVICES")
        .map(|v| format!(" (CUDA_VISIBLE_DEVICES={v:?})"))
        .unwrap_or_default();
    if loaded_library("libcuda.so").is_none() {
        format!(
            "this build links {torch_cuda}, but no NVIDIA driver is installed \
             (libcuda.so.1 could not be loaded): no GPU on this machine{hidden}"
        )
    } else {
        format!(
            "this build links {torch_cuda} and the NVIDIA driver is loaded, but it \
             reports no usable GPU{hidden}"
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module};
    use tch::{Device, Kind, Tensor};

    #[test]
    fn parses_cpu() {
        assert!(matches!(parse_device("cpu"), Ok(Device::Cpu)));
    }

    #[test]
    fn rejects_unknown_devices() {
        for spec in [
            "", "CPU", "gpu", "cuda:", "cuda:x", "cuda:-1", "cuda:0:1", " cpu",
        ] {
            assert!(
                matches!(parse_device(spec), Err(ModelError::InvalidDevice { .. })),
                "{spec:?} was accepted"
            );
        }
    }

    #[test]
    fn cuda_depends_on_what_libtorch_sees() {
        let count = usize::try_from(tch::Cuda::device_count()).unwrap_or(0);
        if tch::Cuda::is_available() {
            assert!(matches!(parse_device("cuda"), Ok(Device::Cuda(0))));
            assert!(matches!(
                parse_device(&format!("cuda:{count}")),
                Err(ModelError::NoSuchCudaDevice { .. })
            ));
        } else {
            for spec in ["cuda", "cuda:0", "cuda:7"] {
                let err = parse_device(spec);
                assert!(
                    matches!(err, Err(ModelError::CudaUnavailable { .. })),
                    "{err:?}"
                );
                let text = err.map(|_| ()).unwrap_err().to_string();
                assert!(
                    text.starts_with(&format!("device {spec:?}: CUDA is not available: ")),
                    "{text}"
                );
                assert!(text.ends_with("; use device cpu"), "{text}");
            }
        }
    }

    /// The reason names what this build links: the default build (.deps/libtorch)
    /// has no libtorch_cuda.so; a `scripts/cargo_cuda.sh` build loads it.
    #[test]
    fn the_reason_says_whether_this_build_links_libtorch_cuda() {
        let reason = cuda_unavailable_reason();
        if links_libtorch_cuda() {
            assert!(reason.contains("libtorch_cuda.so"), "{reason}");
            assert!(!reason.contains("for the CPU only"), "{reason}");
        } else {
            assert!(reason.contains("for the CPU only"), "{reason}");
            assert!(reason.contains("scripts/setup.sh --cuda"), "{reason}");
        }
    }

    /// A real libtorch op on the CPU: proves that tch links and finds libtorch at run
    /// time (the rpath set up by scripts/setup.sh and .cargo/config.toml).
    #[test]
    fn conv2d_forward_matches_hand_computed_values() -> Result<(), ModelError> {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut conv = nn::conv2d(vs.root() / "conv", 1, 2, 2, Default::default());
        let weights =
            Tensor::from_slice(&[1f32, 2., 0., -1., 1., 1., 1., 1.]).f_reshape([2, 1, 2, 2])?; // [out, in, kh, kw]
        let bias = Tensor::from_slice(&[0.5f32, -1.]);
        tch::no_grad(|| -> Result<(), ModelError> {
            conv.ws.f_copy_(&weights)?;
            if let Some(bs) = &mut conv.bs {
                bs.f_copy_(&bias)?;
            }
            Ok(())
        })?;
        let input = Tensor::f_arange(9, (Kind::Float, Device::Cpu))?
            .f_add_scalar(1)?
            .f_reshape([1, 1, 3, 3])?; // [[1, 2, 3], [4, 5, 6], [7, 8, 9]]

        let output = conv.forward(&input); // [1, 2, 2, 2]

        assert_eq!(output.size(), [1, 2, 2, 2]);
        // Channel 0: x[i][j] + 2 x[i][j+1] - x[i+1][j+1] + 0.5.
        // Channel 1: the sum of the 2 x 2 window - 1.
        let expected = [0.5f32, 2.5, 6.5, 8.5, 11., 15., 23., 27.];
        let got = Vec::<f32>::try_from(output.f_flatten(0, -1)?)?;
        assert_eq!(got.len(), expected.len());
        for (i, (g, e)) in got.iter().zip(expected).enumerate() {
            assert!((g - e).abs() < 1e-5, "element {i}: got {g}, expected {e}");
        }
        Ok(())
    }
}
