isocast_test(test_samples SOURCES phantoms_test.cpp dicom_writer_test.cpp
  LIBS isocast_samples isocast_io DCMTK::dcmdata)
# The `isocast phantom` command, run as a process.
isocast_test(test_samples_cli SOURCES cli_phantom_test.cpp LIBS isocast_samples isocast_io)
add_dependencies(test_samples_cli isocast)
