isocast_test(test_dicom
  SOURCES dicom_real_test.cpp dicom_bad_input_test.cpp dicom_phantom_test.cpp reference_nifti.cpp dicom_edit.cpp
  LIBS isocast_io isocast_samples ZLIB::ZLIB DCMTK::dcmdata TBB::tbb)
