#include "bench/peers/peers_vtk.h"

#include <vtkCellArray.h>
#include <vtkFlyingEdges3D.h>
#include <vtkFloatArray.h>
#include <vtkIdList.h>
#include <vtkImageData.h>
#include <vtkNew.h>
#include <vtkPointData.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkSMPTools.h>
#include <vtkShortArray.h>

namespace isocast {

void vtk_threads(int threads) {
  vtkSMPTools::SetBackend("TBB");
  vtkSMPTools::Initialize(threads);
}

namespace {

template <class Array, class T>
void flying_edges(const T* samples, int nx, int ny, int nz, float iso, std::vector<double>* index_xyz,
                  std::vector<unsigned>* triangles) {
  vtkNew<Array> scalars;
  scalars->SetNumberOfComponents(1);
  // save = 1: VTK neither copies nor frees the samples.
  scalars->SetArray(const_cast<T*>(samples), static_cast<vtkIdType>(nx) * ny * nz, 1);
  vtkNew<vtkImageData> image;
  image->SetDimensions(nx, ny, nz);
  image->SetSpacing(1, 1, 1);
  image->SetOrigin(0, 0, 0);
  image->GetPointData()->SetScalars(scalars);
  vtkNew<vtkFlyingEdges3D> fe;
  fe->SetInputData(image);
  fe->SetValue(0, iso);
  fe->ComputeNormalsOff();
  fe->ComputeGradientsOff();
  fe->ComputeScalarsOff();
  fe->InterpolateAttributesOff();
  fe->Update();
  vtkPolyData* out = fe->GetOutput();
  const vtkIdType np = out->GetNumberOfPoints();
  index_xyz->resize(3 * static_cast<std::size_t>(np));
  vtkPoints* pts = out->GetPoints();
  for (vtkIdType i = 0; i < np; ++i) pts->GetPoint(i, &(*index_xyz)[3 * static_cast<std::size_t>(i)]);
  vtkCellArray* polys = out->GetPolys();
  triangles->clear();
  triangles->reserve(3 * static_cast<std::size_t>(polys->GetNumberOfCells()));
  vtkNew<vtkIdList> ids;
  for (polys->InitTraversal(); polys->GetNextCell(ids);)
    if (ids->GetNumberOfIds() == 3)
      for (int c = 0; c < 3; ++c) triangles->push_back(static_cast<unsigned>(ids->GetId(c)));
}

}  // namespace

void vtk_flying_edges(const float* samples, int nx, int ny, int nz, float iso, std::vector<double>* index_xyz,
                      std::vector<unsigned>* triangles) {
  flying_edges<vtkFloatArray>(samples, nx, ny, nz, iso, index_xyz, triangles);
}

void vtk_flying_edges(const short* samples, int nx, int ny, int nz, float iso, std::vector<double>* index_xyz,
                      std::vector<unsigned>* triangles) {
  flying_edges<vtkShortArray>(samples, nx, ny, nz, iso, index_xyz, triangles);
}

}  // namespace isocast
