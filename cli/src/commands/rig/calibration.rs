//! `eyegate rig calibration`: the true calibration file of a rig layout.

pub fn run(layout: &str) -> anyhow::Result<()> {
    let layout = rig::Layout::named(layout).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown layout {layout:?}; known: {}",
            rig::Layout::NAMES.join(", ")
        )
    })?;
    let calibration = layout.calibration();
    print!(
        "# True calibration of the synthetic rig's {:?} layout (id {}).\n{}",
        layout.name,
        calibration.id(),
        calibration.to_toml()
    );
    Ok(())
}
