isocast_test(test_hostile_dicom
  SOURCES hostile_dicom_test.cpp alloc_meter.cpp
  LIBS isocast_io isocast_samples DCMTK::dcmdata DCMTK::dcmjpeg)
