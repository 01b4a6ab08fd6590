//! Mesh files: PLY (read ascii / binary little / big endian; write binary
//! little endian) and Wavefront OBJ (read and write).
