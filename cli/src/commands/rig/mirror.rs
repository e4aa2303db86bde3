//! `eyegate rig mirror`: the mirror scene for LED calibration.

use anyhow::Context;

use imaging::write_pgm;

use super::{SceneArgs, noise_stream, scene_setup};

/// The mirror scene for the LED positions: one view per LED.
pub fn run(args: &SceneArgs) -> anyhow::Result<()> {
    let (layout, sensor) = scene_setup(args)?;
    let views = rig::scenes::mirror_views(&layout);
    for (i, view) in views.iter().enumerate() {
        for (camera, name) in ["left", "right"].iter().enumerate() {
            let pixels = rig::scenes::render_mirror_view(
                &layout,
                view,
                camera,
                sensor,
                noise_stream(args.seed, i, camera),
            );
            write_pgm(
                &args.out.join(name).join(format!("led{}.pgm", view.led + 1)),
                1280,
                1024,
                &pixels,
            )?;
        }
    }
    let truth = serde_json::json!({ "views": views });
    std::fs::write(
        args.out.join("truth.json"),
        serde_json::to_string_pretty(&truth)?,
    )?;
    // What a physicist knows without the images: which image shows which LED, and the housing
    // board's size and pose from the rig's drawing.
    let scene = calibrator::leds::MirrorScene {
        views: views
            .iter()
            .map(|v| calibrator::leds::MirrorViewSpec {
                led: format!("led{}", v.led + 1),
                image: format!("led{}.pgm", v.led + 1),
                board: calibrator::board::BoardSpec {
                    inner_corners: v.board.inner_corners,
                    square_mm: v.board.square_mm,
                },
                board_pose: calibrator::leds::BoardPose {
                    rotation: v.board_pose.rotation,
                    origin_mm: v.board_pose.origin_mm,
                },
            })
            .collect(),
    };
    let scene_path = args.out.join("mirror.toml");
    std::fs::write(
        &scene_path,
        format!(
            "# The mirror scene of `eyegate calibrate leds`: per view, the LED it shows, the image\n\
             # name (in left/ and right/) and the housing board's known pose (world = left camera).\n{}",
            scene.to_toml()
        ),
    )
    .with_context(|| format!("writing {}", scene_path.display()))?;
    eprintln!(
        "wrote {} mirror views, mirror.toml, truth.json and calibration.toml to {}",
        views.len(),
        args.out.display()
    );
    Ok(())
}
