isocast_test(test_samples SOURCES phantoms_test.cpp dicom_writer_test.cpp
  LIBS isocast_samples isocast_io DCMTK::dcmdata)
