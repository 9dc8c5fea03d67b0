// The VTK side of bench/peers, in its own translation unit: VTK 9.1's
// headers do not parse as C++20 (vtkSMPTools.h names a constructor by a
// template-id), so peers_vtk.cpp is compiled as C++17 and sees no isocast
// header.
#pragma once

#include <vector>

namespace isocast {

// VTK's SMP backend (TBB) on this many threads.
void vtk_threads(int threads);

// vtkFlyingEdges3D (Schroeder, Maynard and Geveci 2015) at `iso` on the
// nx x ny x nz samples (i fastest; not copied): the vertices in index
// space (x, y, z per vertex) and the triangles (3 vertex indices each).
// The samples in their own type (float or int16, as isocast's Grid holds them).
void vtk_flying_edges(const float* samples, int nx, int ny, int nz, float iso, std::vector<double>* index_xyz,
                      std::vector<unsigned>* triangles);
void vtk_flying_edges(const short* samples, int nx, int ny, int nz, float iso, std::vector<double>* index_xyz,
                      std::vector<unsigned>* triangles);

}  // namespace isocast
