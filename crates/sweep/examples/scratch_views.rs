use gaitrig_sim::{actor::{Actor, ActorParams}, grid::candidate_grid, synthetic::{render, DEFAULT_DISTORTION}};
fn main() {
    let out = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    std::fs::create_dir_all(&out).unwrap();
    let a = Actor::new(ActorParams::default()).unwrap();
    let g = candidate_grid();
    let t = a.keyframe_times();
    for (ci, c) in g.iter().enumerate() {
        if c.angle_deg as i64 % 45 != 0 { continue; }
        let mut cam = c.camera;
        cam.distortion = DEFAULT_DISTORTION;
        let t0 = std::time::Instant::now();
        let mut r = render::Renderer::new(cam);
        let t1 = t0.elapsed();
        let mesh = a.mesh_at(t[5]);
        let canvas = r.render(&mesh, 5);
        let t2 = t0.elapsed();
        let j = render::encode_jpeg(canvas, 90).unwrap();
        let t3 = t0.elapsed();
        std::fs::write(out.join(format!("{}_{ci}.jpg", c.name)), j).unwrap();
        eprintln!("{} bg {:?} render {:?} enc {:?}", c.name, t1, t2 - t1, t3 - t2);
    }
}
