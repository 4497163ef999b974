//! Run-time device choice: `--device cpu | cuda | cuda:N`, all on Burn's libtorch backend.
//!
//! Burn 0.22 marks its libtorch constructors deprecated (in favour of CubeCL backends, which
//! cannot be built offline here); this is the one place that allows it.

use burn::tensor::Device;

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceSpec {
    Cpu,
    Cuda(usize),
}

#[derive(Debug, thiserror::Error)]
#[error("bad device `{0}`: expected `cpu`, `cuda` or `cuda:N`")]
pub struct DeviceParseError(String);

impl std::str::FromStr for DeviceSpec {
    type Err = DeviceParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        match t.as_str() {
            "cpu" => Ok(DeviceSpec::Cpu),
            "cuda" | "gpu" => Ok(DeviceSpec::Cuda(0)),
            _ => t
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .map(DeviceSpec::Cuda)
                .ok_or_else(|| DeviceParseError(s.to_string())),
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("--device {spec}: {reason}; use --device cpu")]
pub struct DeviceUnavailable {
    spec: String,
    reason: String,
}

impl DeviceSpec {
    /// Checks that libtorch can use the device (a CUDA device that is not there is an error now,
    /// not a panic in the first tensor operation after the data has been loaded).
    pub fn check(&self) -> Result<(), DeviceUnavailable> {
        let DeviceSpec::Cuda(i) = *self else { return Ok(()) };
        let spec = format!("cuda:{i}");
        if !tch::Cuda::is_available() {
            return Err(DeviceUnavailable { spec, reason: "libtorch sees no CUDA device on this machine".into() });
        }
        let n = tch::Cuda::device_count();
        if i as i64 >= n {
            return Err(DeviceUnavailable { spec, reason: format!("this machine has {n} CUDA device(s)") });
        }
        Ok(())
    }

    /// The plain (inference) libtorch device.
    #[allow(deprecated)]
    pub fn device(&self) -> Device {
        match self {
            DeviceSpec::Cpu => Device::libtorch(),
            DeviceSpec::Cuda(i) => Device::libtorch_cuda(*i),
        }
    }

    /// The same device with autodiff, for training.
    pub fn autodiff(&self) -> Device {
        self.device().autodiff()
    }
}

/// Sets libtorch's intra-op CPU thread pool size (process-wide). On a shared or small machine
/// one thread avoids OpenMP oversubscription stalls.
pub fn set_cpu_threads(n: usize) {
    tch::set_num_threads(n.max(1) as i32);
}

/// libtorch's current intra-op CPU thread count.
pub fn cpu_threads() -> usize {
    tch::get_num_threads().max(1) as usize
}

/// Runs `f` with libtorch on `n` intra-op CPU threads, then restores the previous count. Small
/// inference calls (a control step: a few ms of tiny ops) run several times faster on one thread
/// than on two, where OpenMP's wake-ups dominate (`eval.torch_threads`, `train.torch_threads`);
/// `n = 0` keeps the current count.
pub fn with_cpu_threads<T>(n: usize, f: impl FnOnce() -> T) -> T {
    let before = cpu_threads();
    if n == 0 || n == before {
        return f();
    }
    set_cpu_threads(n);
    let out = f();
    set_cpu_threads(before);
    out
}

/// Parses `cpu`, `cuda` or `cuda:N` into a libtorch device (without autodiff).
pub fn parse_device(s: &str) -> Result<Device, DeviceParseError> {
    Ok(s.parse::<DeviceSpec>()?.device())
}

/// Seeds libtorch's global generator (weight initialisation), so that a run is reproducible.
pub fn manual_seed(seed: u64) {
    tch::manual_seed(seed as i64);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_device_names() {
        assert_eq!("cpu".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cpu);
        assert_eq!("CUDA".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(0));
        assert_eq!("cuda:3".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(3));
        for bad in ["cuda:", "cuda:x", "tpu", ""] {
            let err = bad.parse::<DeviceSpec>().unwrap_err().to_string();
            assert!(err.contains("expected `cpu`"), "{err}");
        }
    }

    #[test]
    fn a_missing_cuda_device_is_a_clear_error() {
        assert!(DeviceSpec::Cpu.check().is_ok());
        let far = DeviceSpec::Cuda(64).check().unwrap_err().to_string();
        assert!(far.starts_with("--device cuda:64: ") && far.ends_with("use --device cpu"), "{far}");
        if !tch::Cuda::is_available() {
            let err = DeviceSpec::Cuda(0).check().unwrap_err().to_string();
            assert!(err.contains("no CUDA device"), "{err}");
        }
    }

    #[test]
    fn with_cpu_threads_sets_then_restores() {
        let before = cpu_threads();
        let other = if before == 1 { 2 } else { 1 };
        assert_eq!(with_cpu_threads(other, cpu_threads), other);
        assert_eq!(cpu_threads(), before);
        // 0 keeps the current count.
        assert_eq!(with_cpu_threads(0, cpu_threads), before);
    }
}
