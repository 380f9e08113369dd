<?xml version="1.0" encoding="utf-8"?>
<!-- A GenICam file written for vsd's tests: selectors, masked registers and bit fields as
     real cameras use them. Register map: 0x1000 analog block, 0x2000 trigger control word,
     0x3000 gain per channel (selected by GainSelector, 4 bytes apart), 0x4000 binning word,
     0x5000 line status. -->
<RegisterDescription ModelName="vsdSelectorTest" VendorName="vsd" ToolTip="selectors and masks"
    StandardNameSpace="GEV" SchemaMajorVersion="1" SchemaMinorVersion="1" SchemaSubMinorVersion="0"
    MajorVersion="1" MinorVersion="0" SubMinorVersion="0"
    ProductGuid="8f1e0c2a-1b3d-4e5f-9a6b-7c8d9e0f1a2b" VersionGuid="1a2b3c4d-5e6f-4a7b-8c9d-0e1f2a3b4c5d"
    xmlns="http://www.genicam.org/GenApi/Version_1_1">

  <Category Name="Root" NameSpace="Standard">
    <pFeature>GainSelector</pFeature>
    <pFeature>Gain</pFeature>
    <pFeature>TriggerMode</pFeature>
    <pFeature>TriggerSource</pFeature>
    <pFeature>TriggerDelay</pFeature>
    <pFeature>BinningHorizontal</pFeature>
    <pFeature>BinningVertical</pFeature>
    <pFeature>ReverseX</pFeature>
  </Category>

  <!-- a selector: Gain is one register per channel, picked by GainSelector's value -->
  <Enumeration Name="GainSelector" NameSpace="Standard">
    <EnumEntry Name="All" NameSpace="Standard"><Value>0</Value></EnumEntry>
    <EnumEntry Name="Red" NameSpace="Standard"><Value>1</Value></EnumEntry>
    <EnumEntry Name="Green" NameSpace="Standard"><Value>2</Value></EnumEntry>
    <EnumEntry Name="Blue" NameSpace="Standard"><Value>3</Value></EnumEntry>
    <pValue>GainSelectorValue</pValue>
    <pSelected>Gain</pSelected>
  </Enumeration>
  <Integer Name="GainSelectorValue" NameSpace="Custom">
    <Value>0</Value>
    <Min>0</Min>
    <Max>3</Max>
  </Integer>
  <Integer Name="Gain" NameSpace="Standard">
    <pValue>GainReg</pValue>
    <Min>0</Min>
    <Max>480</Max>
    <Inc>2</Inc>
  </Integer>
  <IntReg Name="GainReg" NameSpace="Custom">
    <Address>0x3000</Address>
    <pIndex Offset="4">GainSelectorValue</pIndex>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>

  <!-- one control word, several features: bit 0 trigger mode, bits 4..6 the source,
       bits 16..31 the delay (bits are numbered from the MSB in a big-endian register) -->
  <Enumeration Name="TriggerMode" NameSpace="Standard">
    <EnumEntry Name="Off" NameSpace="Standard"><Value>0</Value></EnumEntry>
    <EnumEntry Name="On" NameSpace="Standard"><Value>1</Value></EnumEntry>
    <pValue>TriggerModeBit</pValue>
  </Enumeration>
  <MaskedIntReg Name="TriggerModeBit" NameSpace="Custom">
    <Address>0x2000</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Bit>31</Bit>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </MaskedIntReg>
  <Enumeration Name="TriggerSource" NameSpace="Standard">
    <EnumEntry Name="Software" NameSpace="Standard"><Value>0</Value></EnumEntry>
    <EnumEntry Name="Line0" NameSpace="Standard"><Value>1</Value></EnumEntry>
    <EnumEntry Name="Line1" NameSpace="Standard">
      <pIsAvailable>Line1Present</pIsAvailable>
      <Value>2</Value>
    </EnumEntry>
    <pValue>TriggerSourceBits</pValue>
  </Enumeration>
  <MaskedIntReg Name="TriggerSourceBits" NameSpace="Custom">
    <Address>0x2000</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <LSB>27</LSB>
    <MSB>25</MSB>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </MaskedIntReg>
  <Integer Name="TriggerDelay" NameSpace="Standard">
    <pValue>TriggerDelayBits</pValue>
    <Min>0</Min>
    <Max>65535</Max>
  </Integer>
  <MaskedIntReg Name="TriggerDelayBits" NameSpace="Custom">
    <Address>0x2000</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <LSB>15</LSB>
    <MSB>0</MSB>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </MaskedIntReg>

  <!-- a StructReg: binning factors and a mirror flag in one little-endian word -->
  <StructReg Comment="binning word">
    <Address>0x4000</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Endianess>LittleEndian</Endianess>
    <StructEntry Name="BinningHorizontalBits" NameSpace="Custom">
      <LSB>0</LSB>
      <MSB>3</MSB>
    </StructEntry>
    <StructEntry Name="BinningVerticalBits" NameSpace="Custom">
      <LSB>8</LSB>
      <MSB>11</MSB>
    </StructEntry>
    <StructEntry Name="ReverseXBit" NameSpace="Custom">
      <Bit>31</Bit>
    </StructEntry>
  </StructReg>
  <Integer Name="BinningHorizontal" NameSpace="Standard">
    <pValue>BinningHorizontalBits</pValue>
    <Min>1</Min>
    <Max>4</Max>
  </Integer>
  <Integer Name="BinningVertical" NameSpace="Standard">
    <pValue>BinningVerticalBits</pValue>
    <Min>1</Min>
    <Max>4</Max>
  </Integer>
  <Boolean Name="ReverseX" NameSpace="Standard">
    <pValue>ReverseXBit</pValue>
    <OnValue>1</OnValue>
    <OffValue>0</OffValue>
  </Boolean>

  <!-- whether the camera has a second input line: bit 0 of a read-only status register -->
  <Boolean Name="Line1Present" NameSpace="Custom">
    <pValue>Line1PresentBit</pValue>
  </Boolean>
  <MaskedIntReg Name="Line1PresentBit" NameSpace="Custom">
    <Address>0x5000</Address>
    <Length>4</Length>
    <AccessMode>RO</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Bit>31</Bit>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </MaskedIntReg>

  <Port Name="Device" NameSpace="Standard"/>
</RegisterDescription>
