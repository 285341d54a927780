use tch::Device;

/// Parses `cpu`, `cuda` (the first GPU) or `cuda:N`.
pub fn parse_device(s: &str) -> Result<Device, String> {
    match s {
        "cpu" => Ok(Device::Cpu),
        "cuda" => {
            if tch::Cuda::is_available() {
                Ok(Device::Cuda(0))
            } else {
                Err("--device cuda was asked for but libtorch sees no CUDA device".into())
            }
        }
        _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(n)) if (n as i64) < tch::Cuda::device_count() => Ok(Device::Cuda(n)),
            Some(Ok(n)) => Err(format!(
                "no CUDA device {n} (found {})",
                tch::Cuda::device_count()
            )),
            _ => Err(format!(
                "unknown device {s:?}: expected cpu, cuda or cuda:N"
            )),
        },
    }
}
