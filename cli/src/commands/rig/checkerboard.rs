//! `eyegate rig checkerboard`: checkerboard views for camera calibration.

use imaging::write_pgm;

use super::{SceneArgs, noise_stream, scene_setup};

/// Checkerboard views for camera calibration (Zhang + stereo).
pub fn run(args: &SceneArgs) -> anyhow::Result<()> {
    let (layout, sensor) = scene_setup(args)?;
    let board = rig::scenes::Board::THESIS;
    let views = rig::scenes::checkerboard_views(&layout, &board, args.views, args.seed);
    if views.len() < args.views {
        anyhow::bail!(
            "found only {} board poses that both cameras see whole",
            views.len()
        );
    }
    for (i, view) in views.iter().enumerate() {
        for (camera, name) in ["left", "right"].iter().enumerate() {
            let pixels = rig::scenes::render_board_view(
                &layout,
                &board,
                view,
                camera,
                sensor,
                noise_stream(args.seed, i, camera),
            );
            write_pgm(
                &args.out.join(name).join(format!("view_{i:02}.pgm")),
                1280,
                1024,
                &pixels,
            )?;
        }
        eprint!("\rrendered {}/{} checkerboard views", i + 1, views.len());
    }
    let truth = serde_json::json!({ "board": board, "views": views });
    std::fs::write(
        args.out.join("truth.json"),
        serde_json::to_string_pretty(&truth)?,
    )?;
    eprintln!(
        "\nwrote {} views, truth.json and calibration.toml to {}",
        views.len(),
        args.out.display()
    );
    Ok(())
}
