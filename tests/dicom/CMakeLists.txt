isocast_test(test_dicom
  SOURCES dicom_real_test.cpp reference_nifti.cpp
  LIBS isocast_io ZLIB::ZLIB)
