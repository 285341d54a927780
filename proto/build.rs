//! Compiles the .proto files with protox (pure Rust), so no system `protoc` is needed, and
//! keeps the encoded descriptor set for gRPC server reflection.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protos = [
        "selftransfer/v1/common.proto",
        "selftransfer/v1/advisor.proto",
        "selftransfer/v1/learner.proto",
        "tensorboard/event.proto",
    ];
    for p in &protos {
        println!("cargo:rerun-if-changed={p}");
    }
    let fds = protox::compile(protos, ["."])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure().compile_fds(fds)?;
    Ok(())
}
