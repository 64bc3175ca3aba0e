//! Compiles `etmapg.proto` with protox (no system protoc) into the tonic services and prost
//! messages of this crate, and writes its descriptor set for server reflection.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=etmapg.proto");
    let descriptors = protox::compile(["etmapg.proto"], ["."])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("etmapg_descriptor.bin"),
        prost::Message::encode_to_vec(&descriptors),
    )?;
    // A learner keeps an ended experiment's counters in its record (`experiment.json`), so that
    // a restart shows them as they were.
    tonic_prost_build::configure()
        .message_attribute(
            ".etmapg.v1.Accounting",
            "#[derive(serde::Serialize, serde::Deserialize)] #[serde(default)]",
        )
        .compile_fds(descriptors)?;
    Ok(())
}
