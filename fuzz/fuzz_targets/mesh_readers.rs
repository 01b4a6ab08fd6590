//! The PLY and OBJ readers: accepted meshes index their own vertices.
#![no_main]
use std::path::Path;
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    for m in [gaitrig::mesh::io::parse_ply(data, Path::new("x.ply")), gaitrig::mesh::io::parse_obj(data, Path::new("x.obj"))]
        .into_iter()
        .flatten()
    {
        assert!(m.triangles.iter().flatten().all(|&i| (i as usize) < m.vertices.len()));
    }
});
