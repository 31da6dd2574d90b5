use flowshadow::angle::diff_deg;
use flowshadow::estimator::*;
use flowshadow::geometry::Geometry;
use flowshadow::shadow::ShadowModel;
use flowshadow::signal::SpeedLaw;
fn main() {
    let model = ArrayModel {
        geometry: Geometry::default_2x2(),
        shadow: ShadowModel::default(),
        speed_law: SpeedLaw::default(),
        wake: ModelParams::default(),
        fit: FitOptions::default(),
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let amplitude = if args[0] == "unit" {
        Amplitude::Unit
    } else {
        Amplitude::Matched
    };
    let refine: u32 = args[1].parse().unwrap();
    let (a1, a2) = (model.speed_law.magnitude(6.5), model.speed_law.magnitude(8.3));
    let mut e = build(
        Method::Method2,
        model.clone(),
        MethodOptions {
            amplitude,
            refine,
            ..Default::default()
        },
    );
    for alpha in [45.0, -45.0, 90.0, -90.0, 135.0, -135.0f64] {
        let mut line = format!("alpha {alpha:6.1}:");
        let mut sw = 0;
        for phi1 in (0..360).step_by(15) {
            let phi1 = phi1 as f64;
            let phi2 = phi1 + alpha;
            let resp = model.shadow.array_response(
                &model.geometry,
                &[(phi1.to_radians(), a1), (phi2.to_radians(), a2)],
            );
            let rs: Vec<Reading> = resp
                .iter()
                .enumerate()
                .map(|(index, b)| Reading { index, b: *b })
                .collect();
            let est = e.estimate(&rs, None).unwrap();
            let (p1, p2) = (est.phi1_deg.unwrap(), est.phi2_deg.unwrap());
            let d = diff_deg(p1, phi1).abs().max(diff_deg(p2, phi2).abs());
            let s = diff_deg(p2, phi1).abs().max(diff_deg(p1, phi2).abs());
            if s < d {
                sw += 1;
            }
            line += &format!(" {:3.0}{}", d.min(s), if s < d { "*" } else { "" });
        }
        println!("{line}  swapped {sw}");
    }
}
